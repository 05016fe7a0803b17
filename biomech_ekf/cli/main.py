"""``biomech-ekf``: simulate, replay, batch, score, calibrate, play, demo, bench, export-model.

User errors (a bag without the needed topics, millimetre markers, unknown labels, a broken
parameter file, ...) print one line naming the problem and exit with code 2, no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from biomech_ekf.cli.arguments import add_wait_arguments, calibration_window_argument, join_negative_windows
from biomech_ekf.errors import BiomechEkfError, ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import parameters
from biomech_ekf.pipeline.pipeline import PipelineConfig


def _model(path: str | None) -> BodyModel:
    return BodyModel.load(path or parameters.default_model_file())


def _gap(text: str) -> tuple[str, float, float]:
    """'WHAT:START:DURATION' (WHAT = a segment, a label, 'half' or 'all')."""
    try:
        what, start, duration = text.rsplit(":", 2)
        return what, float(start), float(duration)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"'{text}' is not WHAT:START_S:DURATION_S") from exc


def _pipeline_config(params: str | None, variant: str | None) -> tuple[PipelineConfig, dict]:
    values = parameters.check_values(parameters.read_parameter_file(params) if params else {})
    config = parameters.with_variant(parameters.pipeline_config(values), variant)
    return config, values


# ---------------------------------------------------------------------- commands
def cmd_simulate(args: argparse.Namespace) -> int:
    from biomech_ekf.simulation.bag_export import write_session_bag
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    model = _model(args.model)
    config = SimulationConfig(
        duration_s=args.duration,
        seed=args.seed,
        marker_rate_hz=args.marker_rate,
        imu_rate_hz=args.imu_rate,
        imu_phase_spread_s=args.imu_phase_spread_ms / 1000.0,
        imu_stamp_delay_s=args.imu_delay_ms / 1000.0,
        marker_noise_m=args.marker_noise_mm / 1000.0,
        gaps=tuple(args.gap),
        force_plates=args.force_plates,
        motion_style=args.motion,
        speed_factor=args.speed_factor,
        beyond_limits_rad=math.radians(args.beyond_limits_deg),
        marker_placement_m=args.marker_placement_mm / 1000.0,
        segment_scale_fraction=args.segment_scale_pct / 100.0,
        soft_tissue_m=args.soft_tissue_mm / 1000.0,
        accel_axis_error=args.accel_axis_error_pct / 100.0,
        accel_bias_m_s2=args.accel_bias_m_s2,
    )
    session = simulate_session(model, config)
    path = write_session_bag(session, model, args.out, storage=args.storage)
    print(f"wrote {path}: {len(session.marker_frames)} marker frames, {len(session.imu_samples)} IMU samples")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from biomech_ekf.cli.replay import summary_lines
    from biomech_ekf.pipeline.replay import replay_bag

    config, values = _pipeline_config(args.params, args.variant)
    model = _model(args.model or values["model_file"])  # as the node: --params model_file, under --model
    gyro_bias: dict[str, np.ndarray] = {}
    calibration_file = args.calibration or values["calibration_file"]
    if calibration_file:
        from biomech_ekf.calibration.calibration_file import load_calibration

        model, gyro_bias, warnings = load_calibration(calibration_file, model).apply(model)
        for warning in warnings:
            print(f"warning: {warning}", file=sys.stderr)
    result = replay_bag(
        args.bag,
        model,
        config,
        gyro_bias,
        marker_topic=args.marker_topic,
        zero_is_occluded=values["markers.zero_is_occluded"],
        progress=not args.quiet,
        smooth=parameters.smoothing_config(values) if args.smooth else None,
        out=args.out,
        estimated_markers=not args.no_estimated_markers,
    )
    stats = result.pipeline.stats
    for warning in result.pipeline.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if not result.count:
        unknown = sorted(stats.unknown_labels)
        if unknown and not any(label in model.marker_index for label in unknown):
            raise BiomechEkfError(
                f"no marker label of the bag ({', '.join(unknown[:6])}{', ...' if len(unknown) > 6 else ''}) is in "
                f"the model's marker set ({', '.join(model.marker_labels[:6])}, ...): wrong model (--model)?"
            )
        raise BiomechEkfError(f"no estimate produced: {result.pipeline.status_message}")
    print(
        f"wrote {args.out}: {result.count} estimates ({config.variant.value}); "
        f"gated markers {sum(stats.gated_markers.values())}, unknown labels {sum(stats.unknown_labels.values())}, "
        + (
            f"untracked labels {sum(stats.untracked_labels.values())} (the model's untracked_markers), "
            if stats.untracked_labels
            else ""
        )
        + f"late {sum(c.late for c in stats.sources.values())}, resets {stats.resets}"
    )
    for line in summary_lines(result.pipeline, result.invalid_messages, duration_s=result.span_s):
        print(line)
    if result.smoothing is not None:
        print(result.smoothing.summary())
        for note in result.smoothing.notes:
            print(f"note: {note}")
    return 0


def cmd_batch(args: argparse.Namespace) -> int:
    from biomech_ekf.pipeline.batch import FAILED, BatchOptions, run_batch, summary_table

    options = BatchOptions(
        model_file=args.model,
        params_file=args.params,
        variant=args.variant,
        marker_topic=args.marker_topic,
        estimated_markers=not args.no_estimated_markers,
    )
    rows, ignored = run_batch(args.bag_dir, args.out, options, args.jobs, args.ray, progress=not args.quiet)
    if ignored:
        print(f"not rosbag2 recordings, ignored: {', '.join(p.name for p in ignored)}")
    print(summary_table(rows))
    return 1 if any(r.status == FAILED for r in rows) else 0


def cmd_score(args: argparse.Namespace) -> int:
    from biomech_ekf.bag.estimates import JOINT_STATE_FULL
    from biomech_ekf.cli.replay import series_from_trajectory_topic
    from biomech_ekf.evaluation import score
    from biomech_ekf.simulation.bag_export import TRUTH_FULL_TOPIC

    model = _model(args.model)
    estimate = series_from_trajectory_topic(args.out_bag, JOINT_STATE_FULL)
    truth = series_from_trajectory_topic(args.truth_bag, args.truth_topic or TRUTH_FULL_TOPIC)
    unknown = sorted(set(estimate.names) - set(model.coordinate_names))
    if unknown:
        raise ConfigError(f"estimates name coordinates {unknown[:5]} the model has not; pass the model used (--model).")
    kinds = tuple(model.coordinate_kinds[model.coordinate_index(n)] for n in estimate.names)
    groups = tuple(model.coordinate_groups[model.coordinate_index(n)] for n in estimate.names)
    mask = estimate.times_s >= estimate.times_s[0] + args.skip_s
    result = score(estimate, truth, kinds, groups, mask=mask)
    print(result.table())
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "overall": {q: result.overall(q) for q in ("position", "velocity", "acceleration", "effort")},
                    "per_coordinate": {
                        name: {q: float(result.rms[q][i]) for q in result.rms} for i, name in enumerate(result.names)
                    },
                    "samples": result.samples,
                },
                indent=2,
            )
        )
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from biomech_ekf.calibration import calibrate_bag
    from biomech_ekf.calibration.time_offset import TimeOffsetConfig

    calibration = calibrate_bag(
        args.bag,
        _model(args.model),
        static=args.static,
        functional=args.functional,
        time_offsets=args.time_offsets,
        out=args.out,
        time_offset_config=TimeOffsetConfig(max_offset_s=args.max_time_offset),
    )
    print(calibration.summary())
    print(f"wrote {args.out}")
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    from biomech_ekf.nodes.player_node import play_bag

    play_bag(
        args.bag,
        rate=args.rate,
        loop=args.loop,
        clock=args.clock,
        marker_topic=args.marker_topic,
        wait_subscribers=args.wait_subscribers,
        wait_timeout_s=args.wait_timeout,
    )
    return 0


def cmd_export_model(args: argparse.Namespace) -> int:
    from biomech_ekf.cli.export_model import export_model

    for path in export_model(args.model or parameters.default_model_file(), args.out_dir):
        print(f"wrote {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from biomech_ekf.cli.demo import run_demo

    run_demo(Path(args.out_dir), duration_s=args.duration, seed=args.seed)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from biomech_ekf.bench import run_benchmarks

    run_benchmarks(quick=args.quick, json_path=args.json, out_dir=args.out, broad_dir=args.broad_dir)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="biomech-ekf", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="simulate a session with ground truth into a rosbag2")
    p.add_argument("--out", required=True, help="output bag directory (must not exist)")
    p.add_argument("--model", help="model YAML (default: the full body)")
    p.add_argument("--duration", type=float, default=12.0, help="seconds, incl. the still start (default 12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--marker-rate", type=float, default=100.0, help="Hz")
    p.add_argument("--imu-rate", type=float, default=200.0, help="Hz")
    p.add_argument(
        "--imu-phase-spread-ms",
        type=float,
        default=0.0,
        help="unsynchronised IMUs: IMU s sampled s·SPREAD/len(imus) ms after the first (default 0: one shared stamp)",
    )
    p.add_argument(
        "--imu-delay-ms",
        type=float,
        default=0.0,
        help="IMU stamps this much later than the instant sampled: an IMU clock behind the mocap's (default 0)",
    )
    p.add_argument("--marker-noise-mm", type=float, default=1.0)
    p.add_argument("--gap", type=_gap, action="append", default=[], help="WHAT:START_S:DURATION_S (repeatable)")
    p.add_argument("--force-plates", action="store_true", help="add one force plate per foot")
    p.add_argument(
        "--motion",
        choices=["auto", "gait", "generic", "stress"],
        default="auto",
        help="motion style (default auto: gait for a model with hips/knees, else generic)",
    )
    p.add_argument("--speed-factor", type=float, default=1.0, help="multiplies every motion frequency (default 1)")
    p.add_argument(
        "--beyond-limits-deg",
        type=float,
        default=0.0,
        help="the truth may go this far past the URDF joint limits (default 0)",
    )
    p.add_argument(
        "--marker-placement-mm",
        type=float,
        default=0.0,
        help="the subject's markers sit this far (RMS, mm) off the model's positions (default 0)",
    )
    p.add_argument(
        "--segment-scale-pct",
        type=float,
        default=0.0,
        help="the subject's segment lengths differ from the model's by up to ±this %% (default 0)",
    )
    p.add_argument(
        "--soft-tissue-mm",
        type=float,
        default=0.0,
        help="soft-tissue artefact RMS, mm (×1.8 thigh, ×1.4 shank; IMU straps 30 %%; default 0)",
    )
    p.add_argument(
        "--accel-axis-error-pct",
        type=float,
        default=0.0,
        help="each accelerometer reads (I + E) a, E's entries of this std in %% (sensitivity, cross-axis; default 0)",
    )
    p.add_argument(
        "--accel-bias-m-s2",
        type=float,
        default=0.0,
        help="each accelerometer gets a constant bias of random direction, |b| in [0.5, 1] × this (m/s²; default 0)",
    )
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    p.set_defaults(run=cmd_simulate)

    p = sub.add_parser("replay", help="run the pipeline over a bag; write what the node publishes")
    p.add_argument("bag")
    p.add_argument("--out", required=True, help="output bag directory (must not exist)")
    p.add_argument("--model")
    p.add_argument("--calibration", help="calibration YAML")
    p.add_argument("--variant", choices=["markers", "gyro", "full"])
    p.add_argument("--params", help="ROS 2 parameter YAML (config/fusion.yaml format)")
    p.add_argument("--marker-topic", default="/markers")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--smooth",
        action="store_true",
        help="fixed-interval RTS smoother over the pass: smoothed estimates on the same topics (smoothing.*)",
    )
    p.add_argument(
        "--no-estimated-markers", action="store_true", help="do not write /estimated_markers (a faster, smaller bag)"
    )
    p.set_defaults(run=cmd_replay)

    p = sub.add_parser("batch", help="replay every bag of a folder in parallel (process pool or Ray); a summary table")
    p.add_argument("bag_dir", help="folder whose subfolders are rosbag2 recordings")
    p.add_argument("--out", required=True, help="output folder: one bag per input bag, finished ones are skipped")
    p.add_argument("--jobs", type=int, help="parallel replays (default: the number of CPUs)")
    p.add_argument("--ray", metavar="ADDRESS", help="run as Ray tasks: a cluster address, or 'local' (extra [cluster])")
    p.add_argument("--model")
    p.add_argument("--variant", choices=["markers", "gyro", "full"])
    p.add_argument("--params", help="ROS 2 parameter YAML (config/fusion.yaml format)")
    p.add_argument("--marker-topic", default="/markers")
    p.add_argument("--no-estimated-markers", action="store_true", help="do not write /estimated_markers")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=cmd_batch)

    p = sub.add_parser("score", help="RMS errors of a replay against the truth of a simulated bag")
    p.add_argument("out_bag")
    p.add_argument("truth_bag")
    p.add_argument("--model")
    p.add_argument(
        "--truth-topic",
        help="trajectory_msgs/JointTrajectory topic of the truth bag (default /truth/joint_state_full)",
    )
    p.add_argument("--skip-s", type=float, default=0.5, help="ignore the first seconds (convergence)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.set_defaults(run=cmd_score)

    p = sub.add_parser("calibrate", help="IMU-in-segment poses and gyro biases from a bag")
    p.add_argument("bag")
    p.add_argument(
        "--static",
        type=calibration_window_argument,
        required=True,
        help="START:END, subject still: s from the bag start, negative from its end (-2:-1), or header stamps",
    )
    p.add_argument(
        "--functional", type=calibration_window_argument, help="START:END of a movement, for IMUs without clusters"
    )
    p.add_argument(
        "--time-offsets",
        type=calibration_window_argument,
        help="START:END of a movement (every IMU segment turning): each IMU's clock offset from the markers'",
    )
    p.add_argument(
        "--max-time-offset",
        type=float,
        default=0.1,
        help="search the clock offsets within ±this (s; default 0.1; wider risks a periodic movement's false match)",
    )
    p.add_argument("--out", required=True, help="calibration YAML to write")
    p.add_argument("--model")
    p.set_defaults(run=cmd_calibrate)

    p = sub.add_parser("play", help="publish a bag's messages on ROS 2 topics with their timing")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--clock", action="store_true", help="publish /clock")
    p.add_argument("--marker-topic", default="/markers", help="the marker topic --wait-subscribers watches")
    add_wait_arguments(p)
    p.set_defaults(run=cmd_play)

    p = sub.add_parser("demo", help="simulate, replay with the three variants, score, plot")
    p.add_argument("--out-dir", default="biomech_ekf_demo")
    p.add_argument("--duration", type=float, default=12.0)
    p.add_argument("--seed", type=int, default=1)
    p.set_defaults(run=cmd_demo)

    p = sub.add_parser("bench", help="accuracy and speed against the standard pipeline and biorbd")
    p.add_argument("--quick", action="store_true", help="a short run (about 6 min on 2 cores; the full one 45-60)")
    p.add_argument("--json", help="write the results to this JSON file")
    p.add_argument("--out", default="bench_results", help="folder for the tables' plots (default bench_results)")
    p.add_argument("--broad-dir", help="folder of the BROAD .mat trials (default: ../shared/data/broad, if present)")
    p.set_defaults(run=cmd_bench)

    p = sub.add_parser(
        "export-model", help="write a model's URDF, markers.yaml, imus.yaml and the model YAML loading them"
    )
    p.add_argument("--model")
    p.add_argument("--out-dir", required=True)
    p.set_defaults(run=cmd_export_model)

    from biomech_ekf.lab_import.cli import add_parsers as add_lab_parsers

    add_lab_parsers(sub)  # import, scale (real lab data)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(join_negative_windows(sys.argv[1:] if argv is None else argv))
    try:
        return args.run(args)
    except BiomechEkfError as exc:
        print(f"biomech-ekf {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
