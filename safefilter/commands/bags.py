"""``safefilter import-bag`` and ``safefilter replay``: the robot's own ROS bags.

* ``import-bag BAG --out FILE``: a ROS 1 ``.bag`` or ROS 2 bag folder → a T-CBF dataset
  (``.npz``, the simulator's schema, logged-drive labels) and ``FILE.report.json``
  (what was kept and dropped). At a broken message or a clock reset it writes what it
  imported before it to ``FILE.partial.npz`` (and its report) and exits with 1.
* ``replay BAG [--model FILE] --out DIR``: the T-CBF filter over the recorded commands and
  maps; ``DIR/<name>.csv`` (per step: h_now, h_next of the sent command, the filtered
  command, whether it intervened), ``<name>.json`` and ``<name>.png``.

See :mod:`safefilter.bags` and ``docs/robot_logs.md``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from safefilter.cli import register_subcommand


def _add_read_options(p: argparse.ArgumentParser) -> None:
    # fmt: off
    p.add_argument("bag", type=Path, help="ROS 1 .bag file or ROS 2 bag folder")
    p.add_argument("--map-topic", default=None, help="grid_map_msgs/GridMap topic (default: the bag's only one)")
    p.add_argument("--pose-topic", default=None, help="nav_msgs/Odometry or geometry_msgs/PoseStamped topic (default: the bag's only one)")
    p.add_argument("--imu-topic", default=None, help="sensor_msgs/Imu topic (default: the bag's only one, if any)")
    p.add_argument("--cmd-topic", default=None, help="geometry_msgs/Twist or TwistStamped commands sent (default: the bag's only one)")
    p.add_argument("--executed-topic", default=None, help="commands the robot executed, when not the same as --cmd-topic (e.g. after a safety layer)")
    p.add_argument("--layer", default="elevation", help="grid_map layer of the heights (default elevation)")
    p.add_argument("--rate", type=float, default=10.0, help="control rate the messages are synchronized to [Hz] (default 10, the simulator's)")
    p.add_argument("--attitude", choices=("auto", "imu", "pose"), default="auto", help="roll and pitch from the IMU (auto: when the bag has one) or the pose")
    p.add_argument("--clock", choices=("header", "bag"), default="header", help="order and synchronize by header stamps (default) or by the bag's receive times")
    p.add_argument("--max-pose-gap", type=float, default=0.25, help="largest gap between the pose samples around an instant [s] (default 0.25)")
    p.add_argument("--max-map-age", type=float, default=1.0, help="oldest map an instant may use [s] (default 1)")
    p.add_argument("--cmd-timeout", type=float, default=0.5, help="a command older than this counts as zero [s] (default 0.5)")
    p.add_argument("--clock-jump", type=float, default=0.5, help="a stamp going back more than this is a clock reset (error); less: an out-of-order message, dropped [s] (default 0.5)")
    p.add_argument("--skip-broken", action="store_true", help="drop messages that do not deserialize and go on (default: stop there with an error, keeping what came before)")
    p.add_argument("--allow-frame-mismatch", action="store_true", help="accept map and pose frames of different names as the same frame (no tf is read)")
    p.add_argument("--z-offset", type=float, default=0.0, help="added to the pose's z [m]: patch heights are relative to the chassis origin at wheel-centre height (e.g. +0.06 for a base_footprint pose)")
    p.add_argument("--start", type=float, default=None, help="read from this time on, relative to the bag's start [s]")
    p.add_argument("--end", type=float, default=None, help="read up to this time, relative to the bag's start [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    # fmt: on


def _read_config(args: argparse.Namespace) -> Any:
    from safefilter.bags.config import ReadConfig

    return ReadConfig(
        map_topic=args.map_topic,
        pose_topic=args.pose_topic,
        imu_topic=args.imu_topic,
        cmd_topic=args.cmd_topic,
        executed_topic=args.executed_topic,
        layer=args.layer,
        control_rate=args.rate,
        attitude=args.attitude,
        clock=args.clock,
        max_pose_gap=args.max_pose_gap,
        max_map_age=args.max_map_age,
        cmd_timeout=args.cmd_timeout,
        clock_jump=args.clock_jump,
        on_broken="skip" if args.skip_broken else "raise",
        allow_frame_mismatch=args.allow_frame_mismatch,
        z_offset=args.z_offset,
        start_s=args.start,
        end_s=args.end,
    )


def _command_line(name: str) -> str | None:
    return "safefilter " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == [name] else None


# ------------------------------------------------------------------ import-bag
def _import_arguments(p: argparse.ArgumentParser) -> None:
    _add_read_options(p)
    # fmt: off
    p.add_argument("--out", type=Path, required=True, help="dataset file to write (.npz)")
    p.add_argument("--testbed-id", type=int, default=None, help="terrain id of the samples (default: from the bag's name); give bags of the same terrain the same id")
    p.add_argument("--difficulty", default="robot", help="difficulty name of the samples (default robot; or low, medium, high, ...)")
    # fmt: on


def _paths(out: Path) -> tuple[Path, Path]:
    data = out if out.suffix == ".npz" else out.with_name(out.name + ".npz")
    return data, data.with_name(data.stem + ".report.json")


def _write(result: Any, out: Path) -> tuple[Path, Path]:
    data, report = _paths(out)
    data.parent.mkdir(parents=True, exist_ok=True)
    path = result.dataset.save(data)
    report.write_text(json.dumps(result.report.to_dict(), indent=1), encoding="utf-8")
    return path, report


def _import_run(args: argparse.Namespace) -> int:
    from safefilter.bags.errors import BagError
    from safefilter.bags.importer import ImportConfig, import_bag
    from safefilter.errors import ConfigError

    try:
        config = ImportConfig(read=_read_config(args), testbed_id=args.testbed_id, difficulty=args.difficulty)
    except ConfigError as exc:
        print(f"safefilter import-bag: {exc}", file=sys.stderr)
        return 2
    command = _command_line("import-bag")
    try:
        result = import_bag(
            args.bag, config, progress=not args.no_progress, creation={"command": command} if command else None
        )
    except BagError as exc:
        if exc.partial is None:
            raise
        data, _ = _paths(args.out)
        part = data.with_name(data.stem + ".partial.npz")
        path, report = _write(exc.partial, part)
        print(exc.partial.report.summary())
        print(
            f"safefilter import-bag: error: {exc}\nwrote what was imported before it: "
            f"{len(exc.partial.dataset)} samples to {path} (report {report})",
            file=sys.stderr,
        )
        return 1
    path, report = _write(result, args.out)
    ds = result.dataset
    print(result.report.summary())
    print(
        f"{len(ds)} samples: {ds.n_safe} safe, {ds.n_unsafe} unsafe; {int(ds.safe_transition.sum())} safe transitions "
        f"(logged-drive labels) in {result.report.seconds:.1f} s"
    )
    print(f"wrote {path} and {report}")
    return 0


# ------------------------------------------------------------------ replay
def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc


def _replay_arguments(p: argparse.ArgumentParser) -> None:
    _add_read_options(p)
    # fmt: off
    p.add_argument("--model", type=Path, default=None, help="a saved T-CBF model (.json; default: the shipped tcbf_default)")
    p.add_argument("--out", type=Path, default=Path("out/replay"), help="output folder (default out/replay)")
    p.add_argument("--name", default="replay", help="file name of the outputs (default replay)")
    p.add_argument("--u-min", type=_floats, default=(-0.8, -1.5), help="command box lower corner v,omega (default -0.8,-1.5: the planners' box)")
    p.add_argument("--u-max", type=_floats, default=(1.0, 1.5), help="command box upper corner v,omega (default 1.0,1.5)")
    p.add_argument("--on-infeasible", default="brake", help="infeasibility policy (default brake: the paper pauses the robot)")
    p.add_argument("--solver", default="closed_form", help="QP backend (default closed_form)")
    p.add_argument("--footprint-prior", action="store_true", help="fill unknown cells under the robot at each segment's start with the ground plane under its wheels")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    # fmt: on


def _replay_run(args: argparse.Namespace) -> int:
    import torch

    from safefilter.bags.errors import BagError
    from safefilter.bags.replay import ReplayConfig, replay_bag
    from safefilter.barriers.tcbf.barrier import TCBFBarrier
    from safefilter.errors import ConfigError
    from safefilter.filter import SafetyFilter

    try:
        config = ReplayConfig(read=_read_config(args), footprint_prior=args.footprint_prior)
    except ConfigError as exc:
        print(f"safefilter replay: {exc}", file=sys.stderr)
        return 2
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one command at a time: one thread is fastest
    try:
        barrier = TCBFBarrier.from_file(args.model)
        flt = SafetyFilter([barrier], args.u_min, args.u_max, solver=args.solver, on_infeasible=args.on_infeasible)
        try:
            result = replay_bag(args.bag, flt, config, progress=not args.no_progress)
            failed = None
        except BagError as exc:
            if exc.partial is None:
                raise
            result, failed = exc.partial, exc
    finally:
        torch.set_num_threads(threads)
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = result.save_csv(args.out / f"{args.name}.csv")
    json_path = result.save_json(args.out / f"{args.name}.json")
    written = [csv_path, json_path]
    if not args.no_plot:
        written.append(result.plot(args.out / f"{args.name}.png", title=f"{args.bag.name}: replay"))
    print(result.report.summary())
    s = result.summary()
    print(
        f"replayed {s['steps']} steps in {s['segments']} segment(s) with T-CBF "
        f"({args.model or 'shipped model'}, gamma {barrier.gamma:g}): the filter would have changed "
        f"{s['interventions']} commands ({', '.join(f'{k} {v}' for k, v in s['statuses'].items())}); "
        f"{s['sent_with_h_next_below_zero'].get(barrier.name, 0)} sent commands had h_next < 0"
    )
    print("wrote " + ", ".join(map(str, written)))
    if failed is not None:
        print(f"safefilter replay: error: {failed}\n(the outputs hold the steps before it)", file=sys.stderr)
        return 1
    return 0


register_subcommand(
    "import-bag", "import a ROS 1/2 bag of the robot's own drive as a T-CBF dataset", _import_arguments, _import_run
)
register_subcommand(
    "replay", "run the T-CBF filter over a recorded bag: where it would have intervened", _replay_arguments, _replay_run
)
