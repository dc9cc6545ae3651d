"""``usv-command``: the operator's word to a runtime over Zenoh, confirmed by its status.

``usv-command resume`` hands the boat back to a runtime that yielded (another ground station,
a failsafe or the safety pilot took it; docs/runtime.md, "Who is in charge"); ``usv-command
pause`` makes a runtime in charge yield and request HOLD. The command is sent on the runtime's
command key (again every 0.5 s, so a Zenoh route still being set up loses nothing) until its
status says it took effect, or ``--wait`` runs out.

Exit codes: 0 done (the status shows the runtime in charge after ``resume``, yielded after
``pause``); 1 not seen within ``--wait`` (the last status is printed: who has the boat, and
why, e.g. a disarmed vehicle without ``--arm``); 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from runtime.radar_input import DEFAULT_COMMAND_KEY, DEFAULT_STATUS_KEY, OPERATOR_COMMANDS, open_session

RESEND_S = 0.5


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="usv-command", description="Tell a running usv-runtime to resume or pause.",
                                 epilog=__doc__[__doc__.index("Exit codes"):],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=OPERATOR_COMMANDS)
    ap.add_argument("--zenoh-connect", action="append", default=[], metavar="EP", help="e.g. tcp/192.0.2.10:7447")
    ap.add_argument("--zenoh-listen", action="append", default=[], metavar="EP")
    ap.add_argument("--zenoh-config", type=Path, help="a standard Zenoh JSON5 config file")
    ap.add_argument("--command-key", default=DEFAULT_COMMAND_KEY, help="the runtime's --command-key")
    ap.add_argument("--status-key", default=DEFAULT_STATUS_KEY, help="the runtime's --status-key")
    ap.add_argument("--wait", type=float, default=10.0, metavar="S", help="seconds to wait for the runtime's status "
                                                                          "to show the command took effect")
    return ap


def took_effect(command: str, status: dict) -> bool:
    """Whether a status message shows ``command`` done: in charge after resume, yielded after pause."""
    held = (status.get("authority") or {}).get("held")
    return held is True if command == "resume" else held is False


def describe(status: dict | None) -> str:
    if status is None:
        return "no status from the runtime (is it running, and on this Zenoh network?)"
    a = status.get("authority") or {}
    who = "the runtime is in charge" if a.get("held") else f"the runtime has yielded: {a.get('yielded_to')}"
    return f"t {status.get('t')} s, module {status.get('module')}, vehicle mode {(status.get('link') or {}).get('mode')}: {who}"


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not args.wait > 0:
        print(f"usv-command: --wait expects seconds > 0, got {args.wait:g}", file=sys.stderr)
        return 2
    try:
        session = open_session(args.zenoh_connect, args.zenoh_listen, args.zenoh_config)
    except Exception as e:   # zenoh's own errors: a bad endpoint or config file
        print(f"usv-command: cannot open the Zenoh session: {e}", file=sys.stderr)
        return 2
    seen: dict = {"last": None, "done": False}
    lock = threading.Lock()

    def on_status(sample):
        try:
            status = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with lock:
            seen["last"] = status
            seen["done"] |= took_effect(args.command, status)
    try:
        sub = session.declare_subscriber(args.status_key, on_status)
        pub = session.declare_publisher(args.command_key)
        deadline, last_sent = time.monotonic() + args.wait, -RESEND_S
        while time.monotonic() < deadline:
            with lock:
                done = seen["done"]
            if done:
                break
            if time.monotonic() - last_sent >= RESEND_S:
                pub.put(json.dumps({"command": args.command}).encode())
                last_sent = time.monotonic()
            time.sleep(0.02)
        sub.undeclare()
    finally:
        session.close()
    with lock:
        done, last = seen["done"], seen["last"]
    if done:
        print(f"usv-command: {args.command}: done ({describe(last)})")
        return 0
    print(f"usv-command: {args.command}: not seen to take effect within {args.wait:g} s; {describe(last)}",
          file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
