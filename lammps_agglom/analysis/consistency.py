"""Is it the same run? The checks between a dump (its FILE.json), an engine history
(history.csv and the summary.json beside it) and a given T per step, each as one line naming
what differs, or None."""
from __future__ import annotations

import json
import math
import os
from typing import Optional

import numpy as np

from .dump import meta_path, time_per_step_from_meta

def time_per_step_conflict(dump_path, meta, given, name="time_per_step") -> Optional[str]:
    """T per timestep comes from FILE.json when it has dt, V_o, d_o (or L, N_s, Q_v); a given
    value is used only without them. A given value that disagrees with FILE.json (beyond
    1e-9 relative) is a conflict: returns the one-line reason naming both, else None."""
    from_meta = time_per_step_from_meta(meta)
    if given is None or from_meta is None or math.isclose(given, from_meta, rel_tol=1e-9):
        return None
    return (f"{name} {given:.10g} disagrees with {meta_path(dump_path)}, which gives T per "
            f"step dt V_o / d_o = {from_meta:.10g}: T comes from that file when it exists; drop {name} "
            "(it is for dumps without their .json)")



#: A history's columns that the analysis needs.
HISTORY_REQUIRED = ("step", "T", "Q_a", "Q_b")


def history_scene(history_path, rows: dict) -> tuple:
    """(scene, source): the scene block of the summary.json beside a history whose last row
    it matches (same T, Q_a, Q_b, impacts: the summary of the run that wrote the history),
    and that summary's path; (None, None) if there is none."""
    path = os.path.join(os.path.dirname(str(history_path)), "summary.json")
    try:
        with open(path) as fh:
            summary = json.load(fh)
    except (OSError, ValueError):
        return None, None
    if not isinstance(summary, dict) or not isinstance(summary.get("scene"), dict):
        return None, None
    for key in ("T", "Q_a", "Q_b", "impacts"):
        if key not in rows or not len(rows[key]):
            continue
        v = summary.get(key)
        if not isinstance(v, (int, float)) or not math.isclose(float(rows[key][-1]), v,
                                                                rel_tol=1e-12, abs_tol=1e-15):
            return None, None  # another run's summary (or the history is not its run's)
    return summary["scene"], path


def history_time_per_step(rows: dict) -> Optional[float]:
    """T / step of a history's rows with step > 0 (dt V_o / d_o), or None without such rows."""
    step, T = rows.get("step"), rows.get("T")
    if step is None or T is None:
        return None
    k = np.flatnonzero(step > 0)
    return float(T[k[-1]] / step[k[-1]]) if len(k) else None


def scene_difference(history_path, rows, scene, scene_src, dump_path, meta) -> Optional[str]:
    """How a history differs from the scene of a dump (its FILE.json ``meta``), as "X is a
    there and b in FILE.json", or None when nothing that both record differs. Compared: every
    key the history's summary scene (``scene``, from ``scene_src``) and FILE.json both hold,
    then T per step (T / step of the history against dt V_o / d_o)."""
    if not meta:
        return None
    src = meta_path(dump_path)
    for key, there in (scene or {}).items():
        here = meta.get(key)
        if key == "dump_every" or here is None:
            continue
        if isinstance(there, (int, float)) and isinstance(here, (int, float)):
            same = math.isclose(there, here, rel_tol=1e-12) or (there == here)
        else:
            same = there == here
        if not same:
            return f"{key} is {there!r} in {scene_src} and {here!r} in {src}"
    h_tps, d_tps = history_time_per_step(rows), time_per_step_from_meta(meta)
    if h_tps is not None and d_tps is not None and not math.isclose(h_tps, d_tps, rel_tol=1e-9):
        return (f"T per step (T / step) is {h_tps:.10g} in {history_path} and {d_tps:.10g} "
                f"(dt V_o / d_o) in {src}")
    return None


def results_difference(rows, steps, Q_a, Q_b) -> Optional[str]:
    """The first step at which a history's Q_a or Q_b differs (beyond 1e-12) from a dump's
    analysis (steps, Q_a, Q_b arrays), as "at step s Q_a is a in the history and b in the
    dump", or None. Both are aggregate_stats of the same i_agg, so one run's agree exactly."""
    index = {int(s): k for k, s in enumerate(rows["step"])}
    for s, qa, qb in zip(steps, Q_a, Q_b):
        k = index.get(int(s))
        if k is None:
            continue
        for name, h, d in (("Q_a", rows["Q_a"][k], qa), ("Q_b", rows["Q_b"][k], qb)):
            if abs(h - d) > 1e-12:
                return f"at step {int(s)} {name} is {h:.6g} in the history and {d:.6g} in the dump"
    return None

