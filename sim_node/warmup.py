"""``python -m sim_node.warmup``: ``gyro-sim --warm-up`` for several configurations in
one process (``gyro-ident warmup`` runs it for the demo's simulators).

Reads a JSON list of ``gyro-sim`` argument lists on stdin, builds each plan exactly as
``gyro-sim`` does, steps their warm-ups and prints one JSON line ``{"compiled": N,
"seconds": S}`` on stdout. Exit 2 with a one-line message on bad input.
"""

from __future__ import annotations

import json
import sys

from gyro_ident.errors import GyroIdentError
from sim_node.cli import build_parser, build_plan, warm_up_plans


def main() -> int:
    """Entry point; returns the exit status."""
    try:
        argvs = json.loads(sys.stdin.read())
        if not (isinstance(argvs, list)
                and all(isinstance(a, list) and all(isinstance(x, str) for x in a)
                        for a in argvs)):
            raise ValueError("expected a JSON list of lists of strings")
        plans = [build_plan(build_parser().parse_args(argv)) for argv in argvs]
    except (ValueError, GyroIdentError) as err:
        print(f"sim_node.warmup: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(warm_up_plans(plans)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
