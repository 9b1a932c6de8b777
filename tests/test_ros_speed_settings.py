"""What makes the lock step fast, checked for what it does rather than for its speed (speed is
``launch_scripts/bench_ros.sh``'s job): the fast codecs read what the general ones read and
refuse the same messages; the ``cpus`` parameter pins every thread of a real node process and
refuses what it cannot honour; the Fast DDS profile parses and stops the per-message wake-ups of
the writer's event thread; run_stack.sh checks its --cpu."""

from __future__ import annotations

from array import array
import json
import math
import os
from pathlib import Path
import random
import select
import subprocess
import time

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from prospective_repair.cli import bench_ros
from prospective_repair.core.config import ConfigError
from prospective_repair.nodes.cpus import parse_cpus
from prospective_repair.nodes.messages import (_decode_observation_checked, BadMessage,
                                               decode_action, decode_observation, labelled_layout,
                                               MAX_INDICATORS, observation_fields)
from prospective_repair.nodes.wire import ActionReader, ObservationReader, WireFormat

from conftest import PYTHON, REPO_ROOT


PROFILE = REPO_ROOT / 'config' / 'fastdds_profile.xml'


def ros_env(domain: int, profile: Path | None) -> dict[str, str]:
    """The bench's environment for a pair: this domain, localhost discovery, the profile."""
    return bench_ros.ros_env(domain, None if profile is None else str(profile))


# -- the fast codecs ------------------------------------------------------------------------------
def _outcome(fn, arg):
    try:
        return fn(arg)
    except BadMessage as exc:
        return f'BadMessage: {exc}'


def _observation_values(rng: random.Random, k: int) -> list[float]:
    end = rng.random() < 0.1
    start = not end and rng.random() < 0.1
    v = [rng.randrange(100000), rng.randrange(50), 0 if start else rng.randrange(1, 2000),
         rng.randrange(8), 30, 30, rng.randrange(30), rng.randrange(30),
         rng.choice([-0.01, 0.99, 0.0]), int(start), int(end), int(end and rng.random() < 0.5),
         rng.randrange(2), rng.randrange(-1, 2), *(rng.randrange(2) for _ in range(k))]
    return [float(x) for x in v]


def _spoil(rng: random.Random, v: list[float]) -> list[float]:
    v = list(v)
    i = rng.randrange(len(v))
    v[i] = rng.choice([math.nan, math.inf, -math.inf, 0.5, -3.0, 2.0 ** 40, 7.0, 1e301, -0.0,
                       2.0 ** 31, 2.0 ** 31 - 1, 1.0 + 2 ** -40])
    return v


def test_observation_reader_agrees_with_decode_observation():
    """Over valid and spoiled observations of every indicator count, the fast reader returns
    what ``decode_observation`` returns and refuses with the same message."""
    rng = random.Random(7)
    read = ObservationReader()
    refused = 0
    for _ in range(3000):
        k = rng.randrange(MAX_INDICATORS + 1)
        v = _observation_values(rng, k)
        if rng.random() < 0.5:
            v = _spoil(rng, v)
        wire = WireFormat(Float64MultiArray, observation_fields(k))
        fast = wire.encode(v)
        general = serialize_message(Float64MultiArray(data=array('d', v)))  # no labels
        expected = _outcome(decode_observation, Float64MultiArray(data=array('d', v)))
        # the quick checks decide as the field-by-field checker (which names the problem) does
        assert expected == _outcome(_decode_observation_checked, list(v))
        assert _outcome(read, fast) == expected
        assert _outcome(read, general) == expected
        refused += isinstance(expected, str)
    assert 300 < refused < 2700  # both kinds were exercised


def test_wire_format_decodes_only_its_own_layout():
    obs3 = WireFormat(Float64MultiArray, observation_fields(3))
    obs2 = WireFormat(Float64MultiArray, observation_fields(2))
    values = tuple(float(i) for i in range(17))
    assert obs3.decode(obs3.encode(values)) == values
    assert obs2.decode(obs3.encode(values)) is None  # other length
    fields = observation_fields(3)
    same_size = [  # the same length as obs3's messages, another layout: must not be read
        Float64MultiArray(layout=labelled_layout(('Seq',) + fields[1:]),
                          data=array('d', values)),  # one letter of the label differs
        Float64MultiArray(layout=labelled_layout(fields), data=array('d', values)),
    ]
    same_size[1].layout.data_offset = 1
    same_size.append(Float64MultiArray(layout=labelled_layout(fields),
                                       data=array('d', values)))
    same_size[2].layout.dim[0].stride = 99
    for msg in same_size:
        raw = serialize_message(msg)
        assert len(raw) == obs3.size and obs3.decode(raw) is None
    assert obs3.decode(obs3.encode(values)[:-1]) is None  # truncated


@pytest.mark.parametrize('junk', [b'', b'\x00', b'\x00\x01\x00\x00', b'\xff' * 40,
                                  b'\x00\x01\x00\x00' + b'\xff' * 64, b'not CDR at all'])
def test_readers_refuse_bytes_that_are_no_message(junk):
    """Bytes rclpy's deserializer cannot read are a BadMessage (logged and ignored by the
    nodes), not its RMWError."""
    with pytest.raises(BadMessage, match='not a serialized Float64MultiArray'):
        ObservationReader()(junk)
    with pytest.raises(BadMessage, match='not a serialized Int32MultiArray'):
        ActionReader(11, 5, 3)(junk)


def test_action_reader_agrees_with_decode_action():
    rng = random.Random(3)
    read = ActionReader(11, 5, 3)
    for _ in range(2000):
        v = [rng.randrange(-2, 50), rng.randrange(-1, 9), rng.randrange(-1, 9),
             rng.randrange(-1, 6), rng.randrange(-2, 12), rng.randrange(-2, 6),
             rng.randrange(-2, 4)]
        if rng.random() < 0.4:
            v[4:] = [-1, -1, -1]
        msg = Int32MultiArray(data=array('i', v))
        expected = _outcome(lambda m: decode_action(m, 11, 5, 3), msg)
        assert _outcome(read, read.wire.encode(v)) == expected
        assert _outcome(read, serialize_message(msg)) == expected


# -- the cpus parameter ---------------------------------------------------------------------------
@pytest.mark.parametrize('spec, cpus', [('', set()), ('0', {0}), (' 0 , 1 ', {0, 1}),
                                        ('1-3', {1, 2, 3}), ('0,2-3', {0, 2, 3})])
def test_parse_cpus(spec, cpus):
    assert parse_cpus(spec) == cpus


@pytest.mark.parametrize('spec, words', [('a', "'a'"), ('0,,1', "''"), ('3-1', "'3-1'"),
                                         ('-1', "'-1'"), ('0-x', "'0-x'"), ('1_0', "'1_0'"),
                                         ('+1', "'+1'"), ('\u0663', "'\u0663'"),
                                         ('0-1000000000000', 'CPU 1000000000000'),
                                         ('8192', 'CPU 8192')])
def test_parse_cpus_names_the_bad_part(spec, words):
    with pytest.raises(ConfigError, match='parameter cpus') as info:
        parse_cpus(spec)
    assert words in str(info.value)


def _wait_for_line(p: subprocess.Popen, text: str, timeout: float) -> None:
    """Read ``p``'s output until a line holds ``text``; fail after ``timeout`` seconds or if it
    exits first."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([p.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        line = p.stdout.readline()
        if not line:
            pytest.fail(f'exited ({p.wait()}) before {text!r}: {"".join(seen)[-2000:]}')
        seen.append(line)
        if text in line:
            return
    pytest.fail(f'no {text!r} within {timeout} s: {"".join(seen)[-2000:]}')


def _cpus_allowed(pid: int) -> dict[str, str]:
    out = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            status = Path(f'/proc/{pid}/task/{tid}/status').read_text()
            comm = Path(f'/proc/{pid}/task/{tid}/comm').read_text().strip()
        except FileNotFoundError:
            continue
        line = next(ln for ln in status.splitlines() if ln.startswith('Cpus_allowed_list'))
        out[f'{comm}/{tid}'] = line.split(':', 1)[1].strip()
    return out


def test_cpus_parameter_pins_every_thread_of_a_node(domain, tmp_path):
    """A real gridworld_sim process with cpus:=<one CPU>: all its threads, the middleware's
    included, may run on that CPU only; the default leaves them alone."""
    cpu = max(os.sched_getaffinity(0))
    procs = []
    try:
        for spec in (str(cpu), ''):
            procs.append(subprocess.Popen(
                [PYTHON, '-m', 'prospective_repair.nodes.gridworld_sim', '--ros-args',
                 '-p', f'cpus:={spec}' if spec else 'log_period:=0.0'],
                env=ros_env(domain, PROFILE), stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True))
        pinned, free = procs
        for p in procs:  # started: it logs its map line after pinning
            _wait_for_line(p, 'waiting for a learner', timeout=60)
        threads = _cpus_allowed(pinned.pid)
        assert len(threads) >= 4 and any(t.startswith('dds.') for t in threads)
        assert set(threads.values()) == {str(cpu)}, threads
        everything = parse_cpus(','.join(sorted(set(_cpus_allowed(free.pid).values()))))
        assert everything == os.sched_getaffinity(0) or len(os.sched_getaffinity(0)) == 1
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.parametrize('spec, words', [('4096', 'CPU 4096'), ("'0-a'", "'0-a'")])
def test_a_node_refuses_cpus_it_cannot_use(domain, spec, words):
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.nodes.learner', '--ros-args',
                        '-p', f'cpus:={spec}'], env=ros_env(domain, PROFILE),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert 'refusing to start' in r.stderr and 'parameter cpus' in r.stderr
    assert words in r.stderr


def test_run_stack_refuses_a_cpu_it_may_not_use(tmp_path):
    r = subprocess.run(['bash', str(REPO_ROOT / 'launch_scripts' / 'run_stack.sh'), '--cpu',
                        '4096', '--no-record', '--out', str(tmp_path / 'out')],
                       env=dict(os.environ, PROSPECTIVE_REPAIR_SETUP_DONE='1'),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert '--cpu 4096 is not a CPU' in r.stderr
    assert not (tmp_path / 'out' / 'sim.json').exists()


# -- the Fast DDS profile -------------------------------------------------------------------------
# A reliable writer in lock step with a reader in another process; prints how often the writer
# process's Fast DDS event thread went to sleep and woke up (voluntary context switches).
EVENT_WAKES = r"""
import os, sys, time
import rclpy
from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import Int32MultiArray
from prospective_repair.nodes import qos, runtime
role, n = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = Node('wakes_' + role)
done = Future()
if role == 'echo':
    pub = node.create_publisher(Int32MultiArray, 'back', qos.LOCKSTEP_QOS)
    node.create_subscription(Int32MultiArray, 'out', pub.publish, qos.LOCKSTEP_QOS)
else:
    pub = node.create_publisher(Int32MultiArray, 'out', qos.LOCKSTEP_QOS)
    state = {'count': 0, 'wakes0': 0}
    def back(msg):
        state['count'] += 1
        if state['count'] == 1:
            state['wakes0'] = wakes()
        if state['count'] > n:
            done.set_result(wakes() - state['wakes0'])
        else:
            pub.publish(msg)
    def wakes():
        total = 0
        for tid in os.listdir('/proc/self/task'):
            if open(f'/proc/self/task/{tid}/comm').read().startswith('dds.ev'):
                status = open(f'/proc/self/task/{tid}/status').read()
                total += int(status.split('voluntary_ctxt_switches:')[1].split()[0])
        return total
    sub = node.create_subscription(Int32MultiArray, 'back', back, qos.LOCKSTEP_QOS)
    t_end = time.monotonic() + 30
    while (pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0) \
            and time.monotonic() < t_end:
        time.sleep(0.05)
    pub.publish(Int32MultiArray(data=[1, 2, 3]))
executor = runtime.make_executor()
executor.add_node(node)
runtime.spin_until(executor, done)
if role == 'send':
    print('event thread wake-ups', done.result())
"""


def _event_wakes(domain: int, profile: Path | None, n: int = 1000) -> tuple[int, str]:
    env = ros_env(domain, profile)
    echo = subprocess.Popen([PYTHON, '-c', EVENT_WAKES, 'echo', str(n)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        send = subprocess.run([PYTHON, '-c', EVENT_WAKES, 'send', str(n)], env=env,
                              capture_output=True, text=True, timeout=120)
    finally:
        echo.terminate()
        try:
            _, echo_err = echo.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            echo.kill()
            _, echo_err = echo.communicate()
    assert send.returncode == 0, send.stderr[-2000:]
    line = next(ln for ln in send.stdout.splitlines() if ln.startswith('event thread'))
    return int(line.split()[-1]), send.stderr + echo_err


def test_fastdds_profile_parses_and_quiets_the_event_thread(domain, tmp_path):
    """With Fast DDS's defaults the writer's event thread wakes about once per message in lock
    step; with config/fastdds_profile.xml it wakes a few times a second at most. The profile
    parses without an error, and a broken one is reported (so the check above could fail)."""
    n = 1000
    default_wakes, _ = _event_wakes(domain, None, n)
    profile_wakes, err = _event_wakes(domain, PROFILE, n)
    assert 'XMLPARSER' not in err, err[-2000:]
    assert default_wakes > n // 2, default_wakes  # about 1 to 3 per round trip
    assert profile_wakes * 5 < default_wakes, (profile_wakes, default_wakes)  # about 0.05
    broken = tmp_path / 'broken.xml'
    broken.write_text(PROFILE.read_text().replace('<sec>0</sec>', '<sec>zero</sec>'))
    r = subprocess.run([PYTHON, '-c', 'import rclpy; from rclpy.node import Node; '
                        'from std_msgs.msg import String; rclpy.init(); '
                        "Node('x').create_publisher(String, 'x', 10); rclpy.shutdown()"],
                       env=ros_env(domain, broken), capture_output=True, text=True, timeout=60)
    assert 'XMLPARSER' in r.stdout + r.stderr


def test_launch_scripts_use_the_profile_unless_one_is_set(tmp_path, domain):
    """run_sim.sh names the profile it hands the node: the shipped one by default, the
    caller's when FASTRTPS_DEFAULT_PROFILES_FILE is set (a bad seed makes the node exit at
    once, with 2)."""
    mine = tmp_path / 'mine.xml'
    mine.write_text(PROFILE.read_text())
    for env_value, expected in ((None, str(PROFILE)), (str(mine), str(mine))):
        env = dict(os.environ, PROSPECTIVE_REPAIR_SETUP_DONE='1', ROS_DOMAIN_ID=str(domain))
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        if env_value:
            env['FASTRTPS_DEFAULT_PROFILES_FILE'] = env_value
        r = subprocess.run(['bash', str(REPO_ROOT / 'launch_scripts' / 'run_sim.sh'), '--',
                            '-p', 'seed:=-1'], env=env, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, r.stderr[-2000:]
        assert f'Fast DDS profile {expected}' in r.stderr
    for name in ('run_learner.sh', 'run_teacher.sh', 'run_stack.sh'):
        text = (REPO_ROOT / 'launch_scripts' / name).read_text()
        assert ('FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-'
                '$ROOT/config/fastdds_profile.xml}"') in text, name


# -- the bench itself -----------------------------------------------------------------------------
def test_bench_ros_measures_both_sides_in_one_configuration(tmp_path):
    """A short bench_ros run: one JSON object with both measurements, the like-for-like ratio,
    the CPU split per process and main thread, and the targets judged on the headline."""
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.bench_ros', '--steps', '1500',
                        '--repeats', '1', '--configs', 'pinned', '--timeout', '90'],
                       capture_output=True, text=True, timeout=300, cwd=REPO_ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    res = out['configs']['pinned']
    assert out['headline_config'] == 'pinned' and set(out['configs']) == {'pinned'}
    assert res['pinned_to_cpu'] == min(os.sched_getaffinity(0))
    assert res['fastdds_profile'].endswith('config/fastdds_profile.xml')
    assert res['compiled_steps'] is True
    steps, trips = res['sim_learner_steps_per_s'], res['pingpong_round_trips_per_s']
    assert steps > 0 and trips > 0
    assert res['ratio_to_pingpong'] == pytest.approx(steps / trips, rel=0.01)
    assert res['ratio_of_best_repeats'] == res['ratio_to_pingpong']  # one repeat: the same
    cpu = res['cpu_us_per_step']
    assert res['failed_repeats'] == {'pingpong': 0, 'sim_learner': 0, 'later_stage': 0}
    # the later stage: the learner resumed with contingencies, its lane making most steps
    assert res['later_stage_steps_per_s'] > 0
    assert cpu['later_stage']['learner_compiled_share'] > 0.5
    for side, keys in (('pingpong', ('ping', 'pong')), ('sim_learner', ('sim', 'learner'))):
        for k in keys:
            whole, main = cpu[side][f'{k}_process'], cpu[side][f'{k}_main_thread']
            assert 0 < main <= whole * 1.05, (side, k, cpu)
    assert out['met']['steps_per_s'] == (steps >= 4999.5)  # judged before rounding


def test_bench_ros_refuses_an_unknown_configuration():
    r = subprocess.run([PYTHON, '-m', 'prospective_repair.cli.bench_ros', '--configs', 'fast'],
                       capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert r.returncode == 2 and 'unknown fast' in r.stderr
