"""Reading a YAML input file strictly, and the line of each field in it.

:func:`read_yaml_file` reads with :class:`_StrictLoader`, a ``yaml.SafeLoader`` that refuses
duplicate mapping keys (``yaml.safe_load`` keeps the last one silently) and turns every
failure into the caller's error naming the file (and the line and column where PyYAML
knows them). :func:`_node_lines` walks the composed node tree and maps each field path
(``buoys[1].orbit_radius``) to the line PyYAML's marks give it, so that validation
messages can name the line.
"""

from __future__ import annotations

from typing import Any

import yaml

from runtime.mission_checks import MissionError, MissionIssue, _join, _safe_repr


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses duplicate mapping keys (safe_load keeps the last)."""

    def construct_object(self, node, deep=False):
        # PyYAML's scalar constructors let plain Python errors escape for values that match a
        # tag's pattern but do not convert: an int of more than 4300 digits (int() limit),
        # "2001-13-45" (a timestamp with month 13), "!!int 09", "!!float abc", "!!bool maybe"
        # (a KeyError), "!!timestamp yesterday" (an AttributeError). Re-raise them as a
        # ConstructorError with the node's position, so read_yaml_file reports file:line.
        try:
            return super().construct_object(node, deep=deep)
        except (yaml.YAMLError, RecursionError):
            raise  # read_yaml_file reports these itself
        except Exception as exc:  # noqa: BLE001 - whatever a constructor lets out is a bad value
            value = node.value if isinstance(node, yaml.ScalarNode) else node.tag
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {_safe_repr(value)} as {node.tag.rsplit(':', 1)[-1]}: {exc}",
                node.start_mark) from None

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, Any] = {}
            for key_node, _value in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    continue  # unhashable: the base class reports it
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"found duplicate key {_safe_repr(key)} (first at line {first.line + 1})",
                        key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


def _node_lines(node, path: str, out: dict[str, int], depth: int = 0) -> None:
    """Field path → 1-based line, for the levels the schema has (aliases may make cycles)."""
    if depth > 4:
        return
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                key: Any = key_node.value
                if key_node.tag == "tag:yaml.org,2002:int":
                    try:
                        key = int(key)
                    except ValueError:
                        pass
                p = _join(path, key)
                out.setdefault(p, key_node.start_mark.line + 1)
                _node_lines(value_node, p, out, depth + 1)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            p = f"{path}[{i}]"
            out.setdefault(p, item.start_mark.line + 1)
            _node_lines(item, p, out, depth + 1)


def read_yaml_file(source: str, kind: str = "mission", error: type[MissionError] | None = None) -> tuple[Any, Any]:
    """(data, root node) of a YAML file read with the strict loader (duplicate keys refused).
    Every failure — missing or unreadable file, not UTF-8, YAML syntax (with line and column)
    — raises ``error`` (default :class:`MissionError`) naming the file; ``kind`` names the
    file in the messages ("mission", "scenario")."""
    error = error or MissionError

    def fail(message: str, line: int | None = None, column: int | None = None):
        return error(source, [MissionIssue("", message, line, column)])

    try:
        with open(source, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise fail(f"cannot read the {kind} file: no such file") from None
    except IsADirectoryError:
        raise fail(f"cannot read the {kind} file: it is a directory") from None
    except OSError as exc:
        raise fail(f"cannot read the {kind} file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"expected UTF-8 text, got byte 0x{raw[exc.start]:02x} at offset {exc.start}",
                   raw[:exc.start].count(b"\n") + 1) from None
    text = text.removeprefix("\ufeff")

    loader = None
    try:
        loader = _StrictLoader(text)
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = exc.problem or "invalid YAML"
        context = f" ({exc.context})" if exc.context else ""
        raise fail(f"invalid YAML: {problem}{context}", mark.line + 1 if mark else None,
                   mark.column + 1 if mark else None) from None
    except yaml.reader.ReaderError as exc:
        line = text[:exc.position].count("\n") + 1
        raise fail(f"invalid YAML: unacceptable character #x{exc.character:04x} ({exc.reason})", line) from None
    except yaml.YAMLError as exc:
        raise fail(f"invalid YAML: {exc}") from None
    except RecursionError:
        raise fail("invalid YAML: nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, node
