"""`coop_bag play --lock-step`: the player paces `joint_states` on the consumer's
answers, so a replay into a fresh controller reproduces the recorded `effort_commands`
bit for bit, even while two busy processes load both cores; an answer that does not
come ends the replay naming the state; bad options are one line and exit 1; the timed
replay is unchanged.

The bags are short in-process runs (0.4 s, 401 states) recorded through the graph."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from test_bag_helpers import COOP_BAG, assert_one_line_error, ros_env, run_cli, spinning, wait_for
from coop_bag.errors import BagError
from coop_bag.player import Player
from coop_bag.qos import qos_to_dict, recording_qos
from coop_bag.reader import open_bag
from coop_bag.writer import BagWriter
from coop_model import cdr
from coop_model.cooperative import JOINT_NAMES

# timing under load (busy cores, a message storm): alone, after the parallel tests
pytestmark = pytest.mark.alone

DURATION = 0.4
STATES = 401
LAWS = ("joint_space", "object_space", "object_space_force")


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """One recorded in-process run per law."""
    from coop_bringup.case_study import RunOptions, run_in_process

    root = tmp_path_factory.mktemp("lockstep")
    out = {}
    for law in LAWS:
        out[law] = root / law
        summary = run_in_process(RunOptions(law, DURATION, None, None, None, None, out[law]))
        assert summary["missed_commands"] == 0 and summary["recorded"]["/joint_states"] == STATES
    return out


@pytest.fixture(scope="module")
def no_states(tmp_path_factory) -> Path:
    """A bag with /chatter only: nothing to pace a lock-step replay on."""
    path = tmp_path_factory.mktemp("lockstep_chatter") / "chatter"
    writer = BagWriter(path)
    chatter = writer.add_topic("/chatter", "std_msgs/msg/String",
                               [qos_to_dict(recording_qos(True, False, 10))])
    for k in range(10):
        writer.write(chatter, serialize_message(String(data=str(k))), k * 10_000_000)
    writer.close()
    return path


def recorded_commands(bag: Path) -> list[bytes]:
    """The bag's effort_commands, as their CDR bytes, in order."""
    return [bytes(data) for _, _, _, data in open_bag(bag).raw_messages(["/effort_commands"])]


def replay_into_a_fresh_controller(bag: Path, law: str, **player: object
                                   ) -> tuple[list[bytes], Player, float]:
    """Replay ``bag`` into a new ControllerNode (on sim time, like the recorded one) on
    one events executor; returns the commands it published (CDR bytes, in order), the
    player, and the replay's wall time."""
    from coop_bringup.graph import parameters
    from coop_control.controller_node import ControllerNode
    from coop_ros.runtime import make_executor

    context = Context()
    rclpy.init(context=context)
    executor = make_executor(context)
    controller = ControllerNode(context=context, parameter_overrides=parameters(
        {"control_law": law, "use_sim_time": True}))
    listener = Node("replay_listener", context=context)
    commands: list[bytes] = []
    listener.create_subscription(JointState, "effort_commands",
                                 lambda data: commands.append(bytes(data)), 5000, raw=True)
    replay = Player(bag, start_delay=0.2, context=context, **player)
    nodes = (controller, listener, replay)
    for node in nodes:
        executor.add_node(node)
    try:
        deadline = time.monotonic() + 60
        while not replay.done:
            assert time.monotonic() < deadline, f"{len(commands)} commands"
            executor.spin_once(timeout_sec=0.01)
        settle = time.monotonic() + 0.3     # the listener takes the last command
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.01)
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    return commands, replay, replay.wall_s


def assert_bit_for_bit(commands: list[bytes], bag: Path) -> None:
    recorded = recorded_commands(bag)
    states = [cdr.stamp_ns(d) for _, _, _, d in open_bag(bag).raw_messages(["/joint_states"])]
    assert len(recorded) == STATES
    assert [cdr.stamp_ns(c) for c in commands] == states      # every state, in order, once
    assert commands == recorded                                 # and every byte of each


def with_late_reference(bag: Path, out: Path, delay_ns: int) -> Path:
    """A copy of ``bag`` whose joint_reference the recorder took ``delay_ns`` late:
    logged (and written) after the first states, as a recorder whose subscription
    matched the IK's latched publisher late does."""
    import yaml
    source = open_bag(bag)
    writer = BagWriter(out)
    ids = {cid: writer.add_topic(c.topic, source.schemas[c.schema_id].name,
                                 yaml.safe_load(c.metadata.get("offered_qos_profiles", "")) or [])
           for cid, c in source.channels.items()}
    reference = set(source.channel_ids(["/joint_reference"]))
    late = []
    for cid, log_time, _, data in source.raw_messages(None):
        if cid in reference:
            late.append((cid, log_time + delay_ns, bytes(data)))
            continue
        while late and late[0][1] <= log_time:
            writer.write(ids[late[0][0]], late[0][2], late[0][1])
            late.pop(0)
        writer.write(ids[cid], bytes(data), log_time)
    writer.close()
    return out


def test_a_reference_the_recorder_took_late_still_goes_out_before_the_first_state(bags, tmp_path):
    """The first message of each latched topic goes out before the first state: the
    recorded run's controller held its reference before the simulator stepped, so a
    reference logged two periods late (the history DDS delivers once a late
    subscription matches) must not leave the fresh controller without one."""
    late = with_late_reference(bags["object_space"], tmp_path / "late", 2_000_000)
    logged = [t for _, t, _, _ in open_bag(late).raw_messages(["/joint_reference"])]
    assert logged == [2_000_000]
    commands, player, _ = replay_into_a_fresh_controller(late, "object_space", lock_step=True)
    assert player.failure is None and player.answered == STATES
    assert_bit_for_bit(commands, bags["object_space"])


@pytest.mark.parametrize("law", LAWS)
def test_lock_step_replay_reproduces_every_recorded_command_bit_for_bit(bags, law):
    commands, player, _ = replay_into_a_fresh_controller(bags[law], law, lock_step=True)
    assert player.failure is None and player.answered == player.states == STATES
    assert "/effort_commands" not in player.published       # the consumer's, not replayed
    assert_bit_for_bit(commands, bags[law])


@pytest.fixture
def both_cores_busy():
    """Two busy processes, one per core, for the duration of the test."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        time.sleep(0.2)
        yield hogs
    finally:
        for hog in hogs:
            hog.kill()
        for hog in hogs:
            hog.wait(timeout=10)


@pytest.mark.parametrize("law", ["joint_space", "object_space"])
def test_lock_step_replay_loses_nothing_while_both_cores_are_busy(bags, law, both_cores_busy):
    commands, player, wall = replay_into_a_fresh_controller(bags[law], law, lock_step=True)
    assert all(hog.poll() is None for hog in both_cores_busy)   # the load lasted
    assert player.failure is None and player.answered == STATES
    assert_bit_for_bit(commands, bags[law])
    print(f"{law} under load: {len(commands)} of {STATES} commands reproduced, "
          f"lock-step replay {wall:.3f} s wall")


def test_timed_replay_is_unchanged(bags):
    """Without --lock-step the player replays every topic (effort_commands included)
    with the recorded timing, as before."""
    bag = bags["object_space"]
    commands, player, wall = replay_into_a_fresh_controller(
        bag, "object_space", topics=["/effort_commands"])
    assert commands == recorded_commands(bag)           # the recorded ones, replayed
    assert player.states == 0 and player.failure is None
    assert DURATION - 0.05 < wall < DURATION + 0.5


class Consumer:
    """A stand-in consumer: takes joint_states and answers the first ``answers`` of
    them with an effort command stamped like the state."""

    def __init__(self, context, answers: int) -> None:
        self.node = rclpy.create_node("fake_consumer", context=context)
        self.states: list[int] = []
        self._codec = cdr.JointStateCodec(JOINT_NAMES)
        self._answers = answers
        self._pub = self.node.create_publisher(JointState, "effort_commands", 100)
        self.node.create_subscription(JointState, "joint_states", self._on_state, 100, raw=True)

    def _on_state(self, data: bytes) -> None:
        stamp = cdr.stamp_ns(data)
        self.states.append(stamp)
        if len(self.states) <= self._answers:
            self._pub.publish(self._codec.encode(stamp, effort=[0.0] * 6))


def test_an_unanswered_state_ends_the_replay_naming_it(context, bags):
    consumer = Consumer(context, answers=3)
    player = Player(bags["object_space"], lock_step=True, answer_timeout=0.3, context=context)
    try:
        with spinning(context, player, consumer.node):
            assert wait_for(lambda: player.done, 20)
            assert len(consumer.states) == 4            # nothing after the unanswered state
    finally:
        player.destroy_node()
        consumer.node.destroy_node()
    assert player.answered == 3 and player.published["/joint_states"] == 4
    assert player.failure.startswith("no answer on /effort_commands to the /joint_states "
                                     "message stamped 0.003000000 s (state 4 of 401) within "
                                     "0.3 s"), player.failure


def test_cli_exits_2_naming_the_state_that_went_unanswered(context, bags):
    consumer = Consumer(context, answers=0)
    with spinning(context, consumer.node):
        result = run_cli("play", str(bags["joint_space"]), "--lock-step", "--answer-timeout",
                         "0.5", "--delay", "0", timeout=60)
    consumer.node.destroy_node()
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("coop_bag play: error: no answer on /effort_commands to the "
                           "/joint_states message stamped 0.000000000 s (state 1 of 401) "
                           "within 0.5 s"), result.stderr
    assert "0 of 401 joint_states answered" in result.stderr


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_ctrl_c_ends_a_waiting_lock_step_replay_cleanly_without_busy_waiting(context, bags):
    consumer = Consumer(context, answers=1)
    proc = subprocess.Popen([COOP_BAG, "play", str(bags["object_space"]), "--lock-step",
                             "--answer-timeout", "600", "--delay", "0"],
                            env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        with spinning(context, consumer.node):
            assert wait_for(lambda: len(consumer.states) == 2, 30), proc.poll()
            time.sleep(0.5)
            cpu, wall = _cpu_seconds(proc.pid), time.monotonic()
            time.sleep(1.5)                                 # waiting for answer 2
            busy = (_cpu_seconds(proc.pid) - cpu) / (time.monotonic() - wall)
            proc.send_signal(signal.SIGINT)
            _out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        consumer.node.destroy_node()
    err = err.decode()
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert "(interrupted); 1 of 401 joint_states answered" in err, err
    assert busy < 0.25, f"the waiting player used {busy:.0%} of a core"
    assert len(consumer.states) == 2


def test_player_refuses_bad_lock_step_arguments_before_the_node_exists(context, bags, no_states):
    bag = bags["object_space"]
    for kwargs, words in [
            ({"answer_timeout": 0}, "answer_timeout must be a finite number in (0, 1000000]"),
            ({"answer_timeout": -1.0}, "answer_timeout must be"),
            ({"answer_timeout": float("nan")}, "answer_timeout must be"),
            ({"rate": 2.0}, "rate: a lock-step replay goes at the pace"),
            ({"topics": ["/joint_reference"]}, "must include it"),
            ({"topics": ["/joint_states", "/effort_commands"]}, "is the answer topic"),
            ({"answer_topic": "joint_states"}, "the topic the replay is paced on"),
            ({"answer_topic": "bad topic"}, "not a valid ROS topic name"),
            ({"remap": {"/object/pose": "/effort_commands"}}, "nothing may be replayed onto it")]:
        with pytest.raises(BagError) as info:
            Player(bag, lock_step=True, context=context, **kwargs)
        assert words in str(info.value), (kwargs, str(info.value))
    with pytest.raises(BagError, match="no /joint_states messages"):
        Player(no_states, lock_step=True, context=context)
    probe = rclpy.create_node("lockstep_probe", context=context)
    try:
        assert "coop_player" not in probe.get_node_names()
    finally:
        probe.destroy_node()


@pytest.mark.parametrize("extra, words", [
    (["--lock-step", "--answer-timeout", "0"], ("--answer-timeout", "(0, 1000000]", "got 0.0")),
    (["--lock-step", "--answer-timeout", "-2"], ("--answer-timeout", "got -2.0")),
    (["--lock-step", "--answer-timeout", "inf"], ("--answer-timeout", "got inf")),
    (["--answer-timeout", "3"], ("--answer-timeout goes with --lock-step",)),
    (["--lock-step", "--rate", "2"], ("rate", "lock-step")),
])
def test_cli_refuses_bad_lock_step_options_in_one_line(bags, extra, words):
    assert_one_line_error(run_cli("play", str(bags["object_space"]), *extra), *words)


def test_cli_refuses_lock_step_on_a_bag_without_joint_states(no_states):
    assert_one_line_error(run_cli("play", str(no_states), "--lock-step"),
                          "no /joint_states messages", "without --lock-step")
