"""Post-processing of the engine's dump files: aggregate statistics with MDAnalysis, and the
`lammps-agglom stats` and `render` commands.

The engine writes ``dump ID all custom N FILE id i_agg x y z vx vy vz radius ix iy iz``
(``dump_modify ID sort id``, periodic cube, ``units si``) and ``FILE.json`` beside it. One
module per job:

    dump.py               the dump reader: streaming pre-scan (frame and line of a fault),
                          FILE.json, MDAnalysis Universe, DumpError
    consistency.py        is it the same run: a dump's FILE.json against a history.csv (and
                          its summary.json) or a given T per step
    geometry.py           unwrapping across the box, radii of gyration, fractal dimensions
    contacts.py           touching spheres, their clusters, the cross-check with the aggregates
    aggregate_analysis.py AggregateAnalysis (MDAnalysis AnalysisBase), its parameter ranges
    cluster_stats.py      `lammps-agglom stats` (analysis/cluster_stats.py): CSVs and plots
    render.py             `lammps-agglom render` (analysis/render.py): pictures with OVITO

Lengths are in metres (whatever the dump holds; MDAnalysis's nominal Angstrom is ignored), T is
the paper's dimensionless time. Importing this package loads neither numba nor LAMMPS. The names
below are its public API (docs/analysis.md).
"""
from .aggregate_analysis import (AGGREGATE_COLUMNS, FRAME_COLUMNS, PARAMETER_RANGES,
                                 AggregateAnalysis, FrameDetails, NotRunError, check_parameter,
                                 parameter_problem, stats_from_dump)
from .consistency import (HISTORY_REQUIRED, history_scene, history_time_per_step,
                          results_difference, scene_difference, time_per_step_conflict)
from .contacts import DEFAULT_CONTACT_TOL, compare_contacts, contact_clusters, contact_pairs
from .dump import (ENGINE_DUMP_COLUMNS, DumpError, DumpScan, dump_frames, locate_bad_line,
                   meta_path, missing_column_message, open_dump, read_meta, scan_dump,
                   time_per_step_from_meta)
from .geometry import (DEFAULT_FRACTAL_MIN_SIZE, aggregate_geometry, ensemble_dimension,
                       mass_radius_dimension, minimum_image, unwrap_by_contacts,
                       unwrap_by_images)

__all__ = [
    "AGGREGATE_COLUMNS", "FRAME_COLUMNS", "PARAMETER_RANGES", "AggregateAnalysis", "FrameDetails",
    "NotRunError", "check_parameter", "parameter_problem", "stats_from_dump", "HISTORY_REQUIRED",
    "history_scene", "history_time_per_step", "results_difference", "scene_difference",
    "time_per_step_conflict", "DEFAULT_CONTACT_TOL", "compare_contacts", "contact_clusters",
    "contact_pairs", "ENGINE_DUMP_COLUMNS", "DumpError", "DumpScan", "dump_frames",
    "locate_bad_line", "meta_path", "missing_column_message", "open_dump", "read_meta",
    "scan_dump", "time_per_step_from_meta", "DEFAULT_FRACTAL_MIN_SIZE", "aggregate_geometry",
    "ensemble_dimension", "mass_radius_dimension", "minimum_image", "unwrap_by_contacts",
    "unwrap_by_images",
]
