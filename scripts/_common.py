"""Small helpers shared by the scripts (imported as ``_common``: scripts/ is on sys.path when a script runs)."""

from __future__ import annotations

import math

from taskstack._quiet import quiet_native_output  # noqa: F401  (re-exported for the scripts)


def json_safe(obj):
    """Replace NaN/inf floats by None (recursively in dicts and lists) so that summary.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_gif(frames, path, fps: float = 10.0) -> None:
    """Write (H, W, 3) uint8 frames as a looping animated GIF at ``fps`` frames per second (needs Pillow)."""
    import numpy as np

    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover - Pillow comes with the [scripts] and [test] extras
        raise SystemExit("writing a GIF needs Pillow: pip install pillow (or the project's [scripts] extra)") from exc
    if not len(frames):
        raise ValueError("no frames to write")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000.0 / fps)), loop=0)


def cpu_model() -> str | None:
    """The CPU's model name (first ``model name`` of /proc/cpuinfo on Linux, else ``platform.processor()``)."""
    import platform

    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def machine_setup(distributions) -> dict:
    """CPU model, platform, Python, CPU count, load average and the versions of ``distributions``.

    For the header and the JSON document of the benchmarks: timings depend on the host, so every
    result says where it was measured. A distribution that is not installed has version None.
    """
    import os
    import platform
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for name in distributions:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = None
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on Linux
        load = None
    return {
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "load_average": load,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "versions": versions,
    }


def setup_line(setup: dict) -> str:
    """One readable line of :func:`machine_setup`'s document."""
    versions = ", ".join(f"{k} {v}" for k, v in setup["versions"].items() if v is not None)
    return (f"CPU: {setup['cpu_model']} ({setup['cpu_count']} cores, load average {setup['load_average']}), "
            f"{setup['platform']}, python {setup['python']}; {versions}")


def emit_document(doc: dict, out, as_json: bool, print_table) -> None:
    """Write the JSON document ``doc`` to ``out`` (a path, or None) and print it (``as_json``) or its table
    (``print_table(doc)``): the output step every benchmark shares."""
    import json

    text = json.dumps(doc, indent=2)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n", encoding="utf-8")
    if as_json:
        print(text)
    else:
        print_table(doc)


def add_simulation_arguments(parser, what: str) -> None:
    """``--out``, ``--duration``, ``--dt`` and ``--no-plots``: the options of the scripts that simulate
    ``what`` on the kinematic double integrator and write a summary with figures."""
    from pathlib import Path

    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--duration", type=float, default=6.0, help=f"simulated time of {what} in s (default: 6.0)")
    parser.add_argument("--dt", type=float, default=0.01, help="control period in s (default: 0.01, i.e. 100 Hz)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures (summary.json only)")


def add_document_arguments(parser, document: str = "JSON document", progress: bool = True) -> None:
    """``--json``, ``--out`` and (``progress``) ``--no-progress``: the output options of the scripts that
    measure something and report it as a table or as a JSON ``document``."""
    from pathlib import Path

    parser.add_argument("--json", action="store_true", help=f"print the {document} to stdout instead of the table")
    parser.add_argument("--out", type=Path, help=f"also write the {document} to this file")
    if progress:
        parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")

