"""The ONNX policies at run time: open, check against the runtime's encoders, infer.

The three policy files (``goal.onnx``, ``circle.onnx``, ``avoid.onnx``) and
``manifest.json`` live in one models folder (docs/interfaces.md, "Policy files"). This
module opens them with onnxruntime (CPU only, one intra-op and one inter-op thread by
default) and refuses, with :class:`PolicyFileError` naming the file and the problem:

- a missing, empty or unreadable file (truncated, not ONNX: onnxruntime cannot load it);
- a sha256 that differs from ``manifest.json``, or a file the manifest does not list
  (when ``verify_manifest`` and a manifest exists; a malformed manifest is an error too);
- ``usv.format_version`` other than :data:`FORMAT_VERSION`;
- ``usv.module`` other than the module the file is loaded as;
- observation names (``usv.observation_names``) other than those
  :mod:`runtime.observations` builds, or graph inputs/outputs whose names, element types
  or shapes differ from what the runtime feeds: ``obs`` float32 [batch, 3] (goal) /
  [batch, 4] (circle); ``radar_image`` uint8 [batch, 1, H, W] and ``motion`` float32
  [batch, 6] (avoid); output ``rudder`` float32 [batch, 1]; the batch axis dynamic;
- a missing or non-positive ``usv.control_period_s``; a rudder limit other than
  :data:`runtime.conventions.RUDDER_LIMIT_RAD` (the rudder→steering conversion assumes it);
- avoidance: a radar image size (graph and ``usv.radar_image_size_px``) other than the
  runtime encoder's, when one is given; radar range, decay, safety radius and contour
  join distance other than the encoder's (:mod:`runtime.constants` defaults when no
  encoder is given); a beam count other than ``n_beams`` when given.

Only numpy, onnxruntime and the standard library are used: no torch (docs/interfaces.md, direction of imports).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort

from runtime import constants as C
from runtime.conventions import RUDDER_LIMIT_RAD
from runtime.observations import CIRCLE_OBS_NAMES, GOAL_OBS_NAMES, MOTION_NAMES
from runtime.radar_image import CONTOUR_JOIN_MAX_M

FORMAT_VERSION = "1"
"""``usv.format_version`` this loader understands."""

MODULES = ("goal", "circle", "avoid")
OBSERVATION_NAMES = {"goal": GOAL_OBS_NAMES, "circle": CIRCLE_OBS_NAMES, "avoid": MOTION_NAMES}
"""What :mod:`runtime.observations` builds for each module (for avoid: the motion vector)."""

MANIFEST_NAME = "manifest.json"
MODELS_DIR_ENV = "USV_MODELS_DIR"
"""Environment variable that overrides :func:`default_models_dir`."""

NAV_INPUT = "obs"
IMAGE_INPUT = "radar_image"
MOTION_INPUT = "motion"
OUTPUT = "rudder"

_RADAR_FLOAT_KEYS = (  # metadata key, encoder attribute, runtime default
    ("usv.radar_range_m", "range_max_m", C.RADAR_RANGE_M),
    ("usv.radar_decay", "decay", C.RADAR_DECAY),
    ("usv.safety_radius_m", "safety_radius_m", C.SAFETY_RADIUS_M),
    ("usv.radar_join_max_m", "join_max_m", CONTOUR_JOIN_MAX_M),
)


class PolicyFileError(Exception):
    """A policy file (or the manifest) that the runtime refuses; ``str()`` names file and problem."""

    def __init__(self, path, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def default_models_dir() -> Path:
    """The shipped ``models/`` folder.

    ``$USV_MODELS_DIR`` when set; otherwise ``models/`` next to the ``runtime`` package
    (the repository root's ``models/`` for a checkout or an editable install); otherwise
    ``<sys.prefix>/share/usv-autonomy/models`` (where a non-editable install can put them).
    The first existing candidate wins; if none exists the sibling folder is returned, so the
    error message of :func:`load_policies` names the expected place.
    """
    env = os.environ.get(MODELS_DIR_ENV)
    if env:
        return Path(env)
    sibling = Path(__file__).resolve().parent.parent / "models"
    candidates = [sibling, Path(sys.prefix) / "share" / "usv-autonomy" / "models"]
    for c in candidates:
        if (c / MANIFEST_NAME).is_file() or any(c.glob("*.onnx")):
            return c
    return sibling


def read_manifest(models_dir) -> dict | None:
    """``manifest.json`` of a models folder as a dict, None if there is none."""
    path = Path(models_dir) / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except RecursionError:  # json raises it for deeply nested arrays/objects ("[[[[..."), not ValueError
        raise PolicyFileError(path, "manifest is not readable JSON (nested too deeply)") from None
    except (OSError, ValueError) as e:
        raise PolicyFileError(path, f"manifest is not readable JSON ({e})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("modules"), dict):
        raise PolicyFileError(path, "manifest has no 'modules' table")
    return manifest


def manifest_sha256(manifest: dict, manifest_path, onnx_path, module: str) -> str:
    """The sha256 the manifest lists for ``module``'s file; errors if it is not listed."""
    entry = manifest["modules"].get(module)
    name = Path(onnx_path).name
    if not isinstance(entry, dict) or "sha256" not in entry:
        raise PolicyFileError(onnx_path, f"not listed in the manifest {manifest_path} (no entry for module {module!r})")
    if entry.get("file", name) != name:
        raise PolicyFileError(onnx_path, f"the manifest {manifest_path} lists {entry.get('file')!r} for module "
                                         f"{module!r}, not {name!r}")
    return str(entry["sha256"])


def _is_dynamic(dim) -> bool:
    return not isinstance(dim, int)


def _shape_str(shape) -> str:
    return "[" + ", ".join(str(d) if d is not None else "?" for d in shape) + "]"


class OnnxPolicy:
    """One checked policy file: ``rudder(...)`` returns the deterministic rudder in radians.

    Navigation (goal, circle): ``rudder(obs)`` with ``obs`` of shape (D,) → float, or
    (B, D) → float32 array (B,), in the order of :attr:`observation_names`.
    Avoidance: ``rudder(radar_image, motion)`` with a uint8 image (H, W) and motion (6,)
    → float, or images (B, H, W) / (B, 1, H, W) and motion (B, 6) → array (B,).
    Non-finite observations raise ValueError (the caller decides what to do then).
    """

    def __init__(self, path, module: str, *, image_size_px: int | None = None, n_beams: int | None = None,
                 encoder=None, intra_op_threads: int = 1, expected_sha256: str | None = None):
        if module not in MODULES:
            raise ValueError(f"unknown policy module {module!r}; expected one of {MODULES}")
        self.path = Path(path)
        self.module = module
        data = self._read(expected_sha256)
        self.sha256 = hashlib.sha256(data).hexdigest()
        self.orbit_sense: str | None = None
        """Circle policy: the orbit sense it flies when free to choose, as its evaluation in the
        manifest shows (:func:`evaluated_orbit_sense`); None when unknown."""
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(intra_op_threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...)
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise PolicyFileError(self.path, f"not a loadable ONNX model (truncated or corrupt?): {msg}") from None
        try:
            self.metadata: dict[str, str] = dict(self.session.get_modelmeta().custom_metadata_map)
            self._check(image_size_px, n_beams, encoder)
        except UnicodeDecodeError as e:
            # onnxruntime loads a model whose metadata (or a graph input/output name) is not
            # UTF-8 — a corrupted byte in a string — and then raises this when Python reads it.
            raise PolicyFileError(self.path, f"a metadata or graph name string is not UTF-8 (corrupt?): {e}") from None

    # ------------------------------------------------------------------ loading
    def _read(self, expected_sha256: str | None) -> bytes:
        if not self.path.exists():
            raise PolicyFileError(self.path, f"file is missing (the {self.module} policy is expected there)")
        if not self.path.is_file():
            raise PolicyFileError(self.path, "not a regular file")
        try:
            data = self.path.read_bytes()
        except OSError as e:
            raise PolicyFileError(self.path, f"cannot be read ({e})") from None
        if not data:
            raise PolicyFileError(self.path, "file is empty")
        if expected_sha256 is not None:
            sha = hashlib.sha256(data).hexdigest()
            if sha != expected_sha256:
                raise PolicyFileError(self.path, f"sha256 {sha} differs from the manifest's {expected_sha256} "
                                                 "(file modified, truncated or the manifest is stale)")
        return data

    def _meta(self, key: str) -> str:
        if key not in self.metadata:
            raise PolicyFileError(self.path, f"metadata property {key!r} is missing (not exported by export/to_onnx.py?)")
        return self.metadata[key]

    def _meta_float(self, key: str) -> float:
        raw = self._meta(key)
        try:
            value = float(raw)
        except ValueError:
            raise PolicyFileError(self.path, f"metadata property {key!r} = {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise PolicyFileError(self.path, f"metadata property {key!r} = {raw!r} is not finite")
        return value

    def _meta_int(self, key: str) -> int:
        raw = self._meta(key)
        try:
            return int(raw)
        except ValueError:
            raise PolicyFileError(self.path, f"metadata property {key!r} = {raw!r} is not an integer") from None

    def _check(self, image_size_px, n_beams, encoder) -> None:
        """The model-file contract (docs/interfaces.md): metadata, graph signature, radar encoding."""
        names = self._check_metadata()
        self._check_graph(names)
        if self.module == "avoid":
            self._check_radar(image_size_px, n_beams, encoder)

    def _fail(self, problem: str) -> PolicyFileError:
        return PolicyFileError(self.path, problem)

    def _check_metadata(self) -> tuple[str, ...]:
        fail = self._fail
        version = self._meta("usv.format_version")
        if version != FORMAT_VERSION:
            raise fail(f"usv.format_version is {version!r}; this runtime reads version {FORMAT_VERSION!r}")
        module = self._meta("usv.module")
        if module != self.module:
            raise fail(f"is a {module!r} policy (usv.module), but was loaded as the {self.module!r} policy")
        raw_names = self._meta("usv.observation_names")
        try:
            names = tuple(json.loads(raw_names))
        except (ValueError, TypeError):
            raise fail(f"usv.observation_names = {raw_names!r} is not a JSON list") from None
        expected = OBSERVATION_NAMES[module]
        if names != expected:
            raise fail(f"observation names {list(names)} differ from what the runtime builds for {module}: "
                       f"{list(expected)}")
        self.control_period_s = self._meta_float("usv.control_period_s")
        if self.control_period_s <= 0:
            raise fail(f"usv.control_period_s = {self.control_period_s} is not positive")
        self.rudder_limit_rad = self._meta_float("usv.rudder_limit_rad")
        if abs(self.rudder_limit_rad - RUDDER_LIMIT_RAD) > 1e-6:
            raise fail(f"rudder limit {self.rudder_limit_rad} rad differs from the runtime's {RUDDER_LIMIT_RAD} rad")
        self.observation_names = names
        self.training_steps = self._meta_int("usv.training_steps") if "usv.training_steps" in self.metadata else None
        self.seed = self._meta_int("usv.seed") if "usv.seed" in self.metadata else None
        return names

    def _check_graph(self, names: tuple[str, ...]) -> None:
        fail, module = self._fail, self.module
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = {o.name: o for o in self.session.get_outputs()}
        if module == "avoid":
            want_inputs = {IMAGE_INPUT: "tensor(uint8)", MOTION_INPUT: "tensor(float)"}
        else:
            want_inputs = {NAV_INPUT: "tensor(float)"}
        if set(inputs) != set(want_inputs):
            raise fail(f"graph inputs {sorted(inputs)} differ from the {module} contract {sorted(want_inputs)}")
        for name, dtype in want_inputs.items():
            if inputs[name].type != dtype:
                raise fail(f"input {name!r} has element type {inputs[name].type}, expected {dtype}")
        if set(outputs) != {OUTPUT}:
            raise fail(f"graph outputs {sorted(outputs)} differ from the contract ['{OUTPUT}']")
        if outputs[OUTPUT].type != "tensor(float)":
            raise fail(f"output {OUTPUT!r} has element type {outputs[OUTPUT].type}, expected tensor(float)")
        out_shape = list(outputs[OUTPUT].shape)
        if len(out_shape) != 2 or out_shape[1] != 1:
            raise fail(f"output {OUTPUT!r} has shape {_shape_str(out_shape)}, expected [batch, 1]")
        self.image_size_px = None
        self.n_beams = None
        self.radar = {}
        if module != "avoid":
            self._check_vector(inputs[NAV_INPUT], len(names), f"{module} observation {list(names)}")
            self.input_names = (NAV_INPUT,)
            return
        self._check_vector(inputs[MOTION_INPUT], len(names), f"motion vector {list(names)}")
        self.input_names = (IMAGE_INPUT, MOTION_INPUT)
        shape = list(inputs[IMAGE_INPUT].shape)
        if len(shape) != 4 or shape[1] != 1:
            raise fail(f"input {IMAGE_INPUT!r} has shape {_shape_str(shape)}, expected [batch, 1, H, W]")
        if not _is_dynamic(shape[0]):
            raise fail(f"input {IMAGE_INPUT!r} has a fixed batch dimension {shape[0]}; expected a dynamic batch axis")
        if not (isinstance(shape[2], int) and shape[2] == shape[3]):
            raise fail(f"input {IMAGE_INPUT!r} has shape {_shape_str(shape)}; expected a fixed square image")
        self._image_shape = shape

    def _check_vector(self, node, dim: int, what: str) -> None:
        shape = list(node.shape)
        if len(shape) != 2 or shape[1] != dim:
            raise self._fail(f"input {node.name!r} has shape {_shape_str(shape)}, but the runtime's {what} has "
                             f"{dim} values: expected [batch, {dim}]")
        if not _is_dynamic(shape[0]):
            raise self._fail(f"input {node.name!r} has a fixed batch dimension {shape[0]}; expected a dynamic "
                             "batch axis")

    def _check_radar(self, image_size_px, n_beams, encoder) -> None:
        fail, shape = self._fail, self._image_shape
        meta_size = self._meta_int("usv.radar_image_size_px")
        if meta_size != shape[2]:
            raise fail(f"usv.radar_image_size_px = {meta_size} disagrees with the graph's image input "
                       f"{_shape_str(shape)}")
        self.image_size_px = meta_size
        if encoder is not None and image_size_px is None:
            image_size_px = int(encoder.size_px)
        if image_size_px is not None and int(image_size_px) != meta_size:
            raise fail(f"radar image size {meta_size}×{meta_size} px differs from the runtime encoder's "
                       f"{int(image_size_px)}×{int(image_size_px)} px")
        self.n_beams = self._meta_int("usv.radar_beams")
        if n_beams is not None and int(n_beams) != self.n_beams:
            raise fail(f"trained with {self.n_beams} radar beams (usv.radar_beams), the radar has {int(n_beams)}")
        for key, attr, default in _RADAR_FLOAT_KEYS:
            value = self._meta_float(key)
            want = float(getattr(encoder, attr)) if encoder is not None else float(default)
            if abs(value - want) > 1e-9 * max(1.0, abs(want)):
                raise fail(f"{key} = {value} differs from the runtime encoder's {attr} = {want}")
            self.radar[key[len("usv."):]] = value

    # ---------------------------------------------------------------- inference
    def __repr__(self) -> str:
        extra = f", image {self.image_size_px} px" if self.image_size_px else ""
        return f"OnnxPolicy({self.module}, {self.path}{extra})"

    def run(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        """Raw graph call: feeds by input name (batched, contract dtypes) → rudder [B, 1] float32."""
        return self.session.run([OUTPUT], feeds)[0]

    def rudder(self, *inputs):
        """Deterministic rudder angle (rad, + = port), a float for one observation, else an array (B,)."""
        if self.module == "avoid":
            if len(inputs) != 2:
                raise TypeError("the avoid policy takes rudder(radar_image, motion)")
            return self._rudder_avoid(*inputs)
        if len(inputs) != 1:
            raise TypeError(f"the {self.module} policy takes rudder(obs)")
        obs = np.asarray(inputs[0], dtype=np.float32)
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        d = len(self.observation_names)
        if obs.ndim != 2 or obs.shape[1] != d:
            raise ValueError(f"{self.module} observation must have shape ({d},) or (B, {d}) "
                             f"{list(self.observation_names)}, got {np.shape(inputs[0])}")
        if not np.isfinite(obs).all():
            raise ValueError(f"{self.module} observation is not finite: {obs.tolist()}")
        out = self.session.run([OUTPUT], {NAV_INPUT: np.ascontiguousarray(obs)})[0][:, 0]
        return float(out[0]) if single else out

    __call__ = rudder

    def _rudder_avoid(self, radar_image, motion):
        image = np.asarray(radar_image)
        if image.dtype != np.uint8:
            raise TypeError(f"radar_image must be uint8 as RadarImageEncoder produces, got {image.dtype}")
        motion = np.asarray(motion, dtype=np.float32)
        single = image.ndim == 2
        if single:
            image = image[None, None]
        elif image.ndim == 3:
            image = image[:, None]
        motion = motion[None] if motion.ndim == 1 else motion
        n = self.image_size_px
        if image.ndim != 4 or image.shape[1:] != (1, n, n):
            raise ValueError(f"radar_image must be ({n}, {n}), (B, {n}, {n}) or (B, 1, {n}, {n}), "
                             f"got {np.shape(radar_image)}")
        if motion.ndim != 2 or motion.shape != (image.shape[0], len(self.observation_names)):
            raise ValueError(f"motion must be ({len(self.observation_names)},) or (B, {len(self.observation_names)}) "
                             f"matching the images, got {np.shape(motion)}")
        if not np.isfinite(motion).all():
            raise ValueError(f"motion vector is not finite: {motion.tolist()}")
        out = self.session.run([OUTPUT], {IMAGE_INPUT: np.ascontiguousarray(image),
                                          MOTION_INPUT: np.ascontiguousarray(motion)})[0][:, 0]
        return float(out[0]) if single else out


ORBIT_SENSE_SHARE = 0.9
"""A sense counts as the circle policy's own when it flew it in this share of its evaluated
successes (``ccw_fraction_of_successes`` of ``usv-eval circle``)."""


def evaluated_orbit_sense(manifest: dict | None) -> str | None:
    """``cw`` or ``ccw``: the sense the circle policy settled into in at least
    :data:`ORBIT_SENSE_SHARE` of the successful episodes of its PPO evaluation rows in the
    manifest (``modules.circle.evaluation.results[].metrics.ccw_fraction_of_successes``);
    None when the manifest has no such row or the policy flies both."""
    entry = (manifest or {}).get("modules", {}).get("circle") or {}
    rows = (entry.get("evaluation") or {}).get("results") or []
    shares = [r.get("metrics", {}).get("ccw_fraction_of_successes") for r in rows
              if isinstance(r, dict) and r.get("controller") == "ppo"]
    shares = [float(x) for x in shares if isinstance(x, (int, float)) and math.isfinite(x)]
    if not shares:
        return None
    if min(shares) >= ORBIT_SENSE_SHARE - 1e-9:
        return "ccw"
    if max(shares) <= 1.0 - ORBIT_SENSE_SHARE + 1e-9:
        return "cw"
    return None


def load_policy(path, module: str, *, image_size_px: int | None = None, n_beams: int | None = None, encoder=None,
                intra_op_threads: int = 1, verify_manifest: bool = True) -> OnnxPolicy:
    """One policy file, checked (see the module docstring) against the manifest in its folder, if any."""
    if module not in MODULES:
        raise ValueError(f"unknown policy module {module!r}; expected one of {MODULES}")
    path = Path(path)
    expected = None
    manifest = read_manifest(path.parent) if verify_manifest else None
    if manifest is not None:
        if not path.exists():
            raise PolicyFileError(path, f"file is missing (the {module} policy is expected there)")
        expected = manifest_sha256(manifest, path.parent / MANIFEST_NAME, path, module)
    policy = OnnxPolicy(path, module, image_size_px=image_size_px, n_beams=n_beams, encoder=encoder,
                        intra_op_threads=intra_op_threads, expected_sha256=expected)
    if module == "circle":
        policy.orbit_sense = evaluated_orbit_sense(manifest)
    return policy


def load_policies(models_dir=None, modules=MODULES, image_size_px: int | None = None, n_beams: int | None = None,
                  intra_op_threads: int = 1, verify_manifest: bool = True, encoder=None) -> dict[str, OnnxPolicy]:
    """``{module: OnnxPolicy}`` for ``<models_dir>/<module>.onnx`` (default: :func:`default_models_dir`).

    ``image_size_px`` / ``encoder`` (a :class:`runtime.radar_image.RadarImageEncoder`):
    what the runtime will feed the avoidance policy; ``n_beams``: the radar's beam count
    (checked only when given: the encoder accepts any count). All loaded policies must
    share one control period (the runtime acts at it).
    """
    models_dir = Path(models_dir) if models_dir is not None else default_models_dir()
    if not models_dir.is_dir():
        raise PolicyFileError(models_dir, "models folder does not exist")
    policies: dict[str, OnnxPolicy] = {}
    for module in modules:
        policies[module] = load_policy(models_dir / f"{module}.onnx", module, image_size_px=image_size_px,
                                       n_beams=n_beams, encoder=encoder, intra_op_threads=intra_op_threads,
                                       verify_manifest=verify_manifest)
    periods = {m: p.control_period_s for m, p in policies.items()}
    if len(set(periods.values())) > 1:
        first = next(iter(policies.values()))
        raise PolicyFileError(first.path.parent, f"the policies disagree on the control period: {periods}")
    return policies


def control_period_s(policies: dict[str, OnnxPolicy]) -> float:
    """The one control period of a set of loaded policies (they are checked to agree)."""
    return next(iter(policies.values())).control_period_s
