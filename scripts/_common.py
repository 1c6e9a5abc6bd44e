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
