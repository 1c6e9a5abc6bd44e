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
