"""The ``foci`` command line: every sub-command is registered here, in one table.

Each entry names the module and function that implements it (``main(argv) -> int``); modules
are imported only when their command runs, so ``foci config`` does not start Warp or Open3D.
Exit codes: 0 success, 1 a planning / localization failure, 2 bad input (one line on stderr).
"""
from __future__ import annotations

import importlib
import sys

#: name -> (module, function, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "plan": ("foci_ros.tools.commands", "plan_main", "plan one trajectory"),
    "scene": ("foci_ros.tools.commands", "scene_main", "write a built-in scene as a 3DGS PLY"),
    "config": ("foci_ros.tools.commands", "config_main", "print or write the parameter YAML / reference"),
    "localize": ("foci_ros.tools.localize", "main", "localize a recorded LiDAR scan in a splat"),
    "bench": ("foci_ros.tools.bench", "bench_cli", "benchmark harness"),
    "bench-localization": ("foci_ros.tools.bench_localization", "main",
                           "localization benchmark: simulated drives and the real KITTI scans"),
    "eval": ("foci_ros.tools.evaluation", "eval_cli", "evaluation against baselines"),
    "inspect": ("foci_ros.tools.inspect", "main", "a capture's statistics, up axis, ground and free poses"),
    "prepare": ("foci_ros.tools.prepare", "main", "raw capture -> map-frame PLY + parameter YAML"),
}


def usage() -> str:
    """The top-level help text: one line per registered command."""
    width = max(len(n) for n in COMMANDS)
    lines = ["usage: foci COMMAND [options]   (foci COMMAND --help for its options)", "",
             "FOCI trajectory planning on 3D Gaussian splats", "", "commands:"]
    lines += [f"  {name:{width}s}  {help_}" for name, (_, _, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``) to the registered sub-command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    name = argv[0]
    if name not in COMMANDS:
        print(f"foci: error: unknown command '{name}' (choose from {', '.join(COMMANDS)})", file=sys.stderr)
        return 2
    module, func, _ = COMMANDS[name]
    return int(getattr(importlib.import_module(module), func)(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
