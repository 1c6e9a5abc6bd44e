"""Small helpers shared by the scripts (imported as ``_common``: scripts/ is on sys.path when a script runs)."""

from __future__ import annotations

import math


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
