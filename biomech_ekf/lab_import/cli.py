"""``biomech-ekf import`` and ``biomech-ekf scale``: the lab path's subcommands.

``main.build_parser`` calls :func:`add_parsers`; errors are ``BiomechEkfError`` (exit 2).
"""

from __future__ import annotations

import argparse

from biomech_ekf.cli.arguments import window_argument


def cmd_import(args: argparse.Namespace) -> int:
    from biomech_ekf.lab_import import import_files
    from biomech_ekf.lab_import.bag_out import IMPORT_YAML, PLATES_YAML

    path, recording = import_files(
        args.files,
        args.out,
        up=args.up,
        imu_map=args.imu_map,
        loads_xml=args.loads,
        allow_empty_markers=args.allow_empty_markers,
        frame_id=args.frame_id,
        storage=args.storage,
    )
    for note in recording.notes:
        print(note)
    extra = f", {path / PLATES_YAML} (replay --params)" if recording.plates else ""
    print(f"wrote {path} and {path / IMPORT_YAML}{extra}")
    return 0


def cmd_scale(args: argparse.Namespace) -> int:
    from biomech_ekf.lab_import.scaling import scale_from_bag

    result = scale_from_bag(
        args.static_bag,
        args.markers,
        mass_kg=args.mass,
        out_dir=args.out,
        height_m=args.height,
        name=args.name,
        window=args.window,
        reference_pose={} if args.neutral_stance else None,
        functional_bag=args.functional_hips,
    )
    for line in result.summary_lines():
        print(line)
    print(f"wrote {result.model_file} (load it with --model {result.model_file})")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``import`` and ``scale`` to the ``biomech-ekf`` subcommands."""
    p = sub.add_parser("import", help="lab files (TRC, C3D, OpenSim .mot GRF, IMU CSV) into a rosbag2")
    p.add_argument("files", nargs="+", help=".trc, .c3d, .mot (ground reactions), .csv (IMU, needs --imu-map)")
    p.add_argument("--out", required=True, help="output bag directory (must not exist)")
    p.add_argument(
        "--up",
        choices=["y", "z"],
        help="the lab's up axis (default: y for .trc/.mot as OpenSim writes them, z for .c3d); "
        "a Y-up lab is rotated to the Z-up mocap frame",
    )
    p.add_argument("--imu-map", help="YAML column map of the IMU CSV files")
    p.add_argument("--loads", help="OpenSim ExternalLoads XML of the .mot (default: <mot stem>.xml when present)")
    p.add_argument("--allow-empty-markers", action="store_true", help="drop markers that are never visible")
    p.add_argument("--frame-id", default="world", help="frame_id of the markers and wrenches (default world)")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    p.set_defaults(run=cmd_import)

    p = sub.add_parser("scale", help="a subject-specific full-body model from a static trial bag")
    p.add_argument("static_bag", help="bag of a static standing trial (biomech-ekf import)")
    p.add_argument("--markers", required=True, help="marker map YAML (config/marker_maps/)")
    p.add_argument("--mass", type=float, required=True, help="body mass, kg")
    p.add_argument("--height", type=float, help="stature, m (default: from the markers)")
    p.add_argument("--out", required=True, help="output folder: model YAML, URDF, markers.yaml, scaling.yaml")
    p.add_argument("--name", default="subject", help="model name (default subject)")
    p.add_argument(
        "--window", type=window_argument, help="START:END (s from the bag start) of the still part (default all)"
    )
    p.add_argument(
        "--neutral-stance",
        action="store_true",
        help="the subject stood in the model's neutral stance (as for an IMU N-pose): place the markers in "
        "that posture's segment frames instead of the frames the landmarks define (removes the frame tilt a "
        "misplaced landmark gives; wrong if the subject stood otherwise)",
    )
    p.add_argument(
        "--functional-hips",
        metavar="MOVEMENT_BAG",
        help="a movement trial (star arc: each hip flexed, abducted, circumducted) whose marker motion places the "
        "hip centres (SCoRE) instead of the marker map's regression; refused when it moved the hips too little",
    )
    p.set_defaults(run=cmd_scale)
