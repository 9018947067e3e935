"""``coop_bag``: record, play, analyze, animate, recover and inspect rosbag2-compatible MCAP
bags.

    coop_bag record -o DIR [--topics T ...] [--law LAW] [--duration S]
                    [--switch-at T --switch-to LAW] [--params-file FILE] [--use-sim-time]
                    [--ros-args ROS_ARG ... [--]]
    coop_bag play BAG [--rate R] [--start-offset S] [--topics T ...] [--remap OLD:=NEW ...]
                  [--lock-step [--answer-topic T] [--answer-timeout S]]
                  [--ros-args ROS_ARG ... [--]]
    coop_bag analyze BAG [BAG ...] --out DIR [--force] [--position-tolerance M ...]
    coop_bag animate BAG [BAG] [--out FILE.gif|FILE.mp4] [--fps F] [--speed S]
                     [--width PX] [--height PX] [--force]
    coop_bag recover BAG
    coop_bag info BAG

ROS arguments run from --ros-args to the next '--' or the end of the line: coop_bag
options go before --ros-args or after '--'.

Exit status: 0 done; 1 bad input or an expected failure (a bad option value, a
missing, truncated or foreign file, an existing output, an unwritable place, a full
disk), reported in one line naming the cause, without a traceback and before
anything is created or started; 2 from ``analyze`` when a run failed its verdict
(after everything was written), and from ``play --lock-step`` when a state went
unanswered (the line names it).  SIGINT, SIGTERM and SIGHUP end record and play cleanly (the bag
is finished) with status 0.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Callable, NoReturn, Sequence

from coop_model.signals import STOP_SIGNALS
from coop_model.stdout import reader_may_leave
from coop_model.verdict import add_threshold_arguments, thresholds_from_arguments

from .animate import DEFAULT_FPS, DEFAULT_HEIGHT, DEFAULT_SPEED, FPS, PIXELS, SPEED
from .checks import (ANSWER_TIMEOUT, CHUNK_INTERVAL, CHUNK_SIZE, QUEUE_DEPTH, RATE, SECONDS,
                     START_DELAY, START_OFFSET, SWITCH_TIME, Range)
from .errors import BagError
from .metadata import run_custom_data
from .rosargs import ROS_ARGS_HELP, assigned, check_ros_args, split_ros_args

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block) and exit status 1 (bad input;
    2 is ``analyze``'s "a run failed")."""

    def error(self, message: str) -> NoReturn:
        self.exit(1, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Once(argparse.Action):
    """An option that may be given once (a second would silently replace the first)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if getattr(namespace, self.dest) is not None:
            parser.error(f"{option_string} is given twice ({getattr(namespace, self.dest)} and "
                         f"{values}): give one")
        setattr(namespace, self.dest, values)


def _number(limit: Range) -> Callable[[str], float]:
    """An argparse ``type``: the option's number, or an error naming ``limit``."""
    def convert(text: str) -> float:
        try:
            value: object = int(text) if limit.integer else float(text)
        except ValueError:
            value = text
        problem = limit.problem(value)
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return value  # type: ignore[return-value]
    return convert


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    parser = _Parser(prog="coop_bag", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    rec = sub.add_parser("record", help="record topics into a new bag (node coop_recorder)",
                         epilog=ROS_ARGS_HELP)
    rec.add_argument("-o", "--output", required=True, help="new bag directory")
    rec.add_argument("--topics", nargs="+", help="topics to record (default: every topic; "
                                                 "a warning names each that got no message)")
    rec.add_argument("--exclude", nargs="+", default=[], help="topics not to record")
    rec.add_argument("--law", help="control law of the run (custom_data coop.control_law)")
    rec.add_argument("--duration", type=_number(SECONDS), metavar="SECONDS",
                     help="simulated seconds the run was asked for (custom_data coop.duration; "
                          "the analysis judges completeness against it); "
                          f"{SECONDS.describe()}")
    rec.add_argument("--switch-at", type=_number(SWITCH_TIME), metavar="T",
                     help="simulated time of the run's law switch [s] (with --switch-to; "
                          f"custom_data coop.switches); {SWITCH_TIME.describe()}, "
                          "at most --duration")
    rec.add_argument("--switch-to", metavar="LAW", help="law switched to at --switch-at")
    rec.add_argument("--params-file", metavar="FILE", action=_Once,
                     help="the run's resolved ROS 2 parameter file, stored in the bag as the "
                          "attachment parameters.yaml (analyze takes the run's nominal model "
                          "from it)")
    rec.add_argument("--custom", action="append", default=[], metavar="KEY=VALUE",
                     help="extra custom_data entry in metadata.yaml")
    rec.add_argument("--use-sim-time", action="store_true", help="log times from /clock")
    rec.add_argument("--compression", default="zstd", help="chunk compression: zstd, lz4, none")
    rec.add_argument("--chunk-size", type=_number(CHUNK_SIZE), default=786432,
                     help=f"chunk size in bytes; {CHUNK_SIZE.describe()} (default %(default)s)")
    rec.add_argument("--chunk-interval", type=_number(CHUNK_INTERVAL), default=1.0,
                     help="close a chunk at least this often [s] (bounds the loss on a crash); "
                          f"{CHUNK_INTERVAL.describe()} (default %(default)s)")
    rec.add_argument("--queue-depth", type=_number(QUEUE_DEPTH), default=5000,
                     help=f"subscription queue depth; {QUEUE_DEPTH.describe()} "
                          "(default %(default)s)")
    rec.add_argument("--stop-after", type=_number(SECONDS), metavar="SECONDS",
                     help=f"stop after this many wall-clock seconds; {SECONDS.describe()}")

    play = sub.add_parser("play", help="republish a bag with its timing, or in lock-step "
                                       "with a consumer (node coop_player)",
                          epilog=ROS_ARGS_HELP)
    play.add_argument("bag")
    play.add_argument("--rate", type=_number(RATE), default=1.0,
                      help=f"playback speed factor; {RATE.describe()} (default %(default)s)")
    play.add_argument("--start-offset", type=_number(START_OFFSET), default=0.0,
                      help=f"skip this much [s]; {START_OFFSET.describe()}, at most the bag's "
                           "duration (default %(default)s)")
    play.add_argument("--topics", nargs="+", help="topics to replay (default: all)")
    play.add_argument("--remap", nargs="+", action="extend", default=[], metavar="OLD:=NEW")
    play.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    play.add_argument("--delay", type=_number(START_DELAY), default=0.5,
                      help="wait this long [s] for subscribers before starting; "
                           f"{START_DELAY.describe()} (default %(default)s)")
    play.add_argument("--lock-step", action="store_true",
                      help="lock-step replay: after each joint_states message wait for the "
                           "consumer's answer (a message on --answer-topic stamped like the "
                           "state) before publishing what follows; starts once a consumer is "
                           "there; exit 2 when an answer does not come in time")
    play.add_argument("--answer-topic", metavar="TOPIC",
                      help="with --lock-step: the topic of the answers, not replayed "
                           "(default effort_commands)")
    play.add_argument("--answer-timeout", type=_number(ANSWER_TIMEOUT), metavar="SECONDS",
                      help="with --lock-step: wall seconds to wait for one answer; "
                           f"{ANSWER_TIMEOUT.describe()} (default 5)")

    ana = sub.add_parser("analyze", help="metrics.json, report.md and figures from bags, "
                                         "with a verdict per run (exit 2 when one failed)")
    ana.add_argument("bags", nargs="+")
    ana.add_argument("--out", required=True, help="output directory")
    ana.add_argument("--force", action="store_true",
                     help="replace the metrics.json, report.md and figures of an earlier "
                          "analysis in --out (never other files)")
    ana.add_argument("--no-figures", action="store_true")
    add_threshold_arguments(ana)

    anim = sub.add_parser("animate", help="the arms, the disk and the tip forces over time, "
                                          "into a GIF (or an MP4 with ffmpeg); two bags side "
                                          "by side")
    anim.add_argument("bags", nargs="+", metavar="BAG", help="a bag, or two to compare")
    anim.add_argument("-o", "--out", default="motion.gif", metavar="FILE",
                      help="the animation: .gif, or .mp4 where ffmpeg is installed "
                           "(default %(default)s)")
    anim.add_argument("--fps", type=_number(FPS), default=DEFAULT_FPS,
                      help=f"frames per second; {FPS.describe()} (default %(default)g)")
    anim.add_argument("--speed", type=_number(SPEED), default=DEFAULT_SPEED,
                      help="simulated seconds per second of playing time (1: real time); "
                           f"{SPEED.describe()} (default %(default)g)")
    anim.add_argument("--width", type=_number(PIXELS), metavar="PX",
                      help=f"image width [px]; {PIXELS.describe()} (default 450 for one bag, "
                           "800 for two)")
    anim.add_argument("--height", type=_number(PIXELS), default=DEFAULT_HEIGHT, metavar="PX",
                      help=f"image height [px]; {PIXELS.describe()} (default %(default)s)")
    anim.add_argument("--force", action="store_true",
                      help="replace an earlier animation at --out (only a GIF or MP4 file)")

    recover = sub.add_parser("recover", help="rewrite an unfinished bag into a complete one "
                                             "(marked coop.recovered); a complete bag is left "
                                             "untouched")
    recover.add_argument("bag")

    info = sub.add_parser("info", help="summary of a bag")
    info.add_argument("bag")
    return parser


def _install_stop_handlers() -> threading.Event:
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    for signum in STOP_SIGNALS:
        signal.signal(signum, handler)
    return stop


#: after Ctrl-C, the recorder keeps taking what DDS already holds until nothing has come
#: for this long [s] (at most DRAIN_LIMIT s): the last states a finished simulator sent
DRAIN_QUIET, DRAIN_LIMIT = 0.3, 5.0


def _spin_until(node: object, done: Callable[[], bool], stop: threading.Event,
                received: Callable[[], int] | None = None,
                stopped: Callable[[], bool] = lambda: False) -> None:
    """Spin ``node`` until ``done()`` or ``stop``; then, with ``received`` (a count of
    messages taken), drain what already arrived before returning, unless ``stopped()``
    (nothing more can be written)."""
    from coop_ros.runtime import make_executor, spin_until

    executor = make_executor()
    executor.add_node(node)
    try:
        spin_until(executor, lambda: stop.is_set() or done())
        if received is not None and not stopped():
            last, quiet_since, limit = received(), time.monotonic(), time.monotonic() + DRAIN_LIMIT
            while time.monotonic() - quiet_since < DRAIN_QUIET and time.monotonic() < limit:
                executor.spin_once(timeout_sec=0.02)
                if received() != last:
                    last, quiet_since = received(), time.monotonic()
    finally:
        executor.remove_node(node)
        executor.shutdown()


def _ros_init(ros_args: list[str]) -> None:
    """rclpy for the node, with ``ros_args`` (that passed :func:`check_ros_args`)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from coop_ros.dds import use_project_profile

    use_project_profile()
    rclpy.init(args=["coop_bag", *ros_args], signal_handler_options=SignalHandlerOptions.NO)


def _check_laws(*names: str | None) -> None:
    """BagError unless each name given is a law the controller knows (a plugin's too)."""
    from coop_control.laws import UnknownLawError, law_class

    for option, name in zip(("--law", "--switch-to"), names):
        if name is not None:
            try:
                law_class(name, option)
            except UnknownLawError as exc:
                raise BagError(str(exc)) from None


def _record(args: argparse.Namespace, ros_args: list[str]) -> int:
    import rclpy

    from coop_model.parameters import load_parameter_file

    from .losses import describe
    from .provenance import read_parameters_file
    from .recorder import NODE_NAME, Recorder

    parameters = None if args.params_file is None else read_parameters_file(args.params_file)
    period = None if args.params_file is None else load_parameter_file(args.params_file).get("control_period")
    custom = {}
    for item in args.custom:
        if "=" not in item:
            raise BagError(f"--custom {item!r} is not KEY=VALUE")
        key, value = item.split("=", 1)
        custom[key] = value
    if (args.switch_at is None) != (args.switch_to is None):
        raise BagError("--switch-at and --switch-to go together: give both or neither")
    if args.switch_to is not None and not args.switch_to.strip():
        raise BagError("--switch-to must name a law, got ''")
    if args.switch_at is not None and args.duration is not None and args.switch_at > args.duration:
        raise BagError(f"--switch-at must lie in [0, {args.duration}] (the --duration), "
                       f"got {args.switch_at}")
    if args.switch_to is not None and args.law is None:
        raise BagError("--switch-to needs --law, the law that runs before the switch (the run's "
                       "label and the first half of its analysis)")
    _check_laws(args.law, args.switch_to)
    if args.switch_to is not None and args.switch_to == args.law:
        raise BagError(f"--switch-to {args.switch_to}: that law is already running (--law)")
    check_ros_args(ros_args, NODE_NAME)
    if args.use_sim_time and assigned(ros_args, NODE_NAME, "use_sim_time") is False:
        raise BagError("--use-sim-time and -p use_sim_time:=false contradict each other: "
                       "give one of them")
    switches = [] if args.switch_at is None else [(args.switch_at, args.switch_to)]
    custom.update(run_custom_data(args.duration, switches))
    stop = _install_stop_handlers()
    _ros_init(ros_args)
    try:
        recorder = Recorder(args.output, topics=args.topics, law=args.law, custom_data=custom,
                            use_sim_time=args.use_sim_time, compression=args.compression,
                            chunk_size=args.chunk_size, chunk_interval=args.chunk_interval,
                            queue_depth=args.queue_depth, exclude=args.exclude,
                            parameters_yaml=parameters, control_period=period)
        deadline = None if args.stop_after is None else time.monotonic() + args.stop_after
        try:
            _spin_until(recorder, lambda: recorder.error is not None or
                        (deadline is not None and time.monotonic() >= deadline), stop,
                        received=lambda: recorder.pending + sum(recorder.message_counts().values()),
                        stopped=lambda: recorder.error is not None)
        finally:
            recorder.close()
            error = recorder.error
            counts = recorder.message_counts()
            silent = recorder.silent_topics()
            losses = describe(recorder.losses)
            recorder.destroy_node()
        if error is None:
            print(f"recorded {sum(counts.values())} messages to {args.output}; {losses}",
                  file=sys.stderr)
        for topic in silent:
            print(f"coop_bag record: warning: no message recorded on {topic} (selected with "
                  f"--topics): is it published, and spelled right?", file=sys.stderr)
        if error is not None:
            raise error
    finally:
        rclpy.try_shutdown()
    return 0


def _play(args: argparse.Namespace, ros_args: list[str]) -> int:
    import rclpy

    from .player import ANSWER_TOPIC, DEFAULT_ANSWER_TIMEOUT, NODE_NAME, Player, parse_remaps

    remap = parse_remaps(args.remap)
    if not args.lock_step:
        for option, value in (("--answer-topic", args.answer_topic),
                              ("--answer-timeout", args.answer_timeout)):
            if value is not None:
                raise BagError(f"{option} goes with --lock-step")
    lock_step = {} if not args.lock_step else {
        "lock_step": True,
        "answer_topic": ANSWER_TOPIC if args.answer_topic is None else args.answer_topic,
        "answer_timeout": (DEFAULT_ANSWER_TIMEOUT if args.answer_timeout is None
                           else args.answer_timeout)}
    check_ros_args(ros_args, NODE_NAME)
    stop = _install_stop_handlers()
    _ros_init(ros_args)
    try:
        player = Player(args.bag, rate=args.rate, start_offset=args.start_offset,
                        topics=args.topics, remap=remap, clock=not args.no_clock,
                        start_delay=args.delay, **lock_step)
        try:
            _spin_until(player, lambda: player.done, stop)
        finally:
            published = sum(player.published.values())
            failure, done, wall = player.failure, player.done, player.wall_s
            player.destroy_node()
        stopped = "" if done else " (interrupted)"
        if not args.lock_step:
            print(f"published {published} messages{stopped}", file=sys.stderr)
        else:
            took = "" if wall is None else f" in {wall:.2f} s"
            print(f"published {published} messages{took}{stopped}; {player.answered} of "
                  f"{player.states} joint_states answered on {player.answer_topic}",
                  file=sys.stderr)
        if failure is not None:
            print(f"coop_bag play: error: {failure}", file=sys.stderr)
            return 2
    finally:
        rclpy.try_shutdown()
    return 0


def _analyze(args: argparse.Namespace) -> int:
    from .analysis import analyze, model_warning
    from .verdicts import verdict_of

    try:
        thresholds = thresholds_from_arguments(args)
    except ValueError as exc:
        raise BagError(str(exc)) from None
    document = analyze(args.bags, args.out, figures=not args.no_figures, thresholds=thresholds,
                       force=args.force)
    warning = model_warning(document)
    if warning:
        print(f"coop_bag analyze: warning: {warning}", file=sys.stderr)
    failed = 0
    for name, metrics in document["laws"].items():
        verdict = verdict_of(metrics)
        failed += not verdict.passed
        ss = metrics["steady_state"]
        print(f"{name}: {verdict.summary()}; object_error={ss['object_error']} "
              f"internal_wrench={ss['internal_wrench']} arm2_tip_force={ss['arm2_tip_force']}")
    print(f"wrote {args.out}/metrics.json and report.md")
    if failed:
        print(f"coop_bag analyze: {failed} of {len(document['laws'])} runs failed their verdict",
              file=sys.stderr)
        return 2
    return 0


def _animate(args: argparse.Namespace) -> int:
    from .animate import animate

    result = animate(args.bags, args.out, fps=args.fps, speed=args.speed, width=args.width,
                     height=args.height, force=args.force,
                     warn=lambda line: print(f"coop_bag animate: warning: {line}",
                                             file=sys.stderr))
    print(result.summary())
    return 0


def _recover(args: argparse.Namespace) -> int:
    from .recover import recover_bag

    result = recover_bag(args.bag)
    if not result["recovered"]:
        print(f"{args.bag}: complete, nothing to recover")
        return 0
    print(f"recovered {result['messages']} messages into {args.bag}, marked coop.recovered "
          f"(read stopped at: {result['stopped']})")
    return 0


def _info(args: argparse.Namespace) -> int:
    from .metadata import LOSSES_RECORD
    from .provenance import PARAMETERS_ATTACHMENT, SOFTWARE_RECORD
    from .reader import open_bag

    bag = open_bag(args.bag)
    stats = bag.statistics
    start, end = stats.message_start_time, stats.message_end_time
    parameters = bag.attachments.get(PARAMETERS_ATTACHMENT)
    print(json.dumps({
        "path": str(bag.mcap_path), "law": bag.law, "custom_data": bag.custom_data,
        "parameters": None if parameters is None else {
            "attachment": parameters.name, "media_type": parameters.media_type,
            "bytes": len(parameters.data)},
        "software": bag.metadata_records.get(SOFTWARE_RECORD),
        "messages": stats.message_count, "duration_s": (end - start) * 1e-9,
        "start_ns": start, "chunks": len(bag.chunk_indexes),
        "compression": sorted({i.compression for i in bag.chunk_indexes}),
        "topics": {t: {"type": bag.topics[t], "count": c}
                   for t, c in sorted(bag.message_counts().items())},
        "missed": bag.metadata_records.get(LOSSES_RECORD),
    }, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``coop_bag`` console script."""
    own, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(own)
    try:
        if ros_args and args.command not in ("record", "play"):
            raise BagError(f"{args.command} takes no ROS arguments (--ros-args is for record "
                           f"and play)")
        if args.command == "record":
            return _record(args, ros_args)
        if args.command == "play":
            return _play(args, ros_args)
        if args.command == "analyze":
            return _analyze(args)
        if args.command == "animate":
            return _animate(args)
        if args.command == "recover":
            return _recover(args)
        with reader_may_leave():    # ``coop_bag info | head``
            return _info(args)
        return 0                    # the reader went away: all is said
    except BagError as exc:
        print(f"coop_bag {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
