"""The simulator's side of the lock step, without rclpy: what ``gridworld_sim`` sends, and why.

``SimSession`` owns the world and its sequence numbers. Its methods take what arrives (an
action's bytes, a curriculum command) and return what the node publishes, in order: an
observation's bytes, or an episode's statistics (a dict, for ``episode_stats``). It keeps the
protocol's bookkeeping:

- sequence numbers: each observation has the next ``seq``; an action answers one, and only an
  answer to the latest one, for the world's episode and step, moves the world;
- repeats: an answer to an observation sent again (``resend``) is counted and ignored;
- the command queue: the teacher's commands wait by episode (at most 100), a command by hand
  (episode -1) wins at the next episode start, a command for an episode already started is
  stale; without ``wait_for_command`` an episode starts with the last command;
- resuming (``SimState``, ``resume``): the next observation is ``seq + 1`` and the episode that
  was cut starts again.

With ``compiled`` (the node's ``compiled_steps``, the default), the steps that do not end an
episode are made by ``sim_lane.WorldStepLane``, one compiled call from the action's bytes to the
observation's, with the same checks and results as the Python path, which takes the world back
for everything else.

With a ``state_file``, the simulator keeps its place in that small file (``SimState``: the
``seq`` and episode of the observation it is about to publish, and whether that episode's
statistics are out), written through a shared memory map before each observation goes out, so
it survives a SIGKILL at any moment. Started again with ``resume:=true``, it goes on from there:
the next observation is ``seq + 1`` (the run's sequence has no gap and no repeat) and the
episode that was cut restarts from step 0 with its command, which the teacher's latched history
still holds. The cut episode's steps are repeated; ``sim.json: resumed`` says which.
"""

from __future__ import annotations

import mmap
import os
import struct
import time
from typing import TYPE_CHECKING

from .messages import BadMessage, Command, decode_command, observation_values
from .sim_lane import WorldStepLane
from .wire import ActionReader, WireFormat
from ..core.config import ConfigError
from ..core.world import GridWorld, Percept

if TYPE_CHECKING:
    from collections.abc import Callable

    from rclpy.impl.rcutils_logger import RcutilsLogger
    from std_msgs.msg import Int32MultiArray

WAITING_PEERS, WAITING_COMMAND, RUNNING, STOPPED = 'waiting_peers', 'waiting_command', \
    'running', 'stopped'


class SimState:
    """The simulator's place in a run, in a 32-byte file mapped into memory: a magic, then as
    float64 the ``seq`` and ``episode`` of the latest observation (copied from its bytes before
    it is published) and 1.0 once that episode's statistics are published. Each write is a
    store into the shared mapping, which the kernel keeps when the process is killed."""

    MAGIC = b'PRSIMST1'
    SIZE = 32

    def __init__(self, path: str) -> None:
        self.path = path
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size != self.SIZE:
                os.ftruncate(fd, self.SIZE)
            self.mm = mmap.mmap(fd, self.SIZE)
        finally:
            os.close(fd)

    @classmethod
    def read(cls, path: str) -> tuple[int, int, bool]:
        """``(seq, episode, stats_out)`` of a state file; ConfigError naming what is wrong."""
        try:
            with open(path, 'rb') as fh:
                blob = fh.read(cls.SIZE + 1)
        except FileNotFoundError:
            raise ConfigError(f'state_file {path}: no such file, nothing to resume') from None
        except OSError as exc:
            raise ConfigError(f'state_file {path}: cannot read it ({exc.strerror})') from None
        if len(blob) != cls.SIZE or not blob.startswith(cls.MAGIC):
            raise ConfigError(f'state_file {path}: not a simulator state file ({len(blob)} '
                              f'bytes, expected {cls.SIZE} starting with {cls.MAGIC!r})')
        seq, episode, out = struct.unpack_from('<3d', blob, 8)
        if not (seq >= 0 and episode >= 0 and seq == int(seq) and episode == int(episode)
                and out in (0.0, 1.0)):
            raise ConfigError(f'state_file {path}: damaged (seq {seq}, episode {episode}, '
                              f'stats flag {out})')
        return int(seq), int(episode), out == 1.0

    @classmethod
    def open(cls, path: str, resume: bool, session: SimSession) -> tuple[SimState | None,
                                                                         dict | None]:
        """The node's ``state_file`` (None for '') and, with ``resume``, where ``session`` goes
        on from (logged); ConfigError if the file is unusable."""
        resumed = None
        if resume:
            if not path:
                raise ConfigError('resume is true but state_file is empty')
            r = resumed = {'state_file': path, **session.resume(*cls.read(path))}
        state = None
        if path:
            try:
                state = cls(path)
            except OSError as exc:
                raise ConfigError(f'state_file {path}: {exc.strerror}') from None
            state.start()
        if resumed is not None:
            session.log.warning(
                f'resumed from {r["state_file"]}: the last observation was seq {r["last_seq"]}; '
                f'episode {r["episode"]} starts '
                + ('again from step 0 (it was cut)' if r['cut_episode'] else 'next')
                + f', at seq {r["last_seq"] + 1}')
        return state, resumed

    def start(self) -> None:
        self.mm[0:8] = self.MAGIC

    def note(self, obs: bytes, at: int) -> None:
        """The observation about to go out: its seq and episode, as its own bytes."""
        self.mm[8:24] = obs[at:at + 16]
        self.mm[24:32] = b'\0' * 8

    def stats_out(self) -> None:
        self.mm[24:32] = struct.pack('<d', 1.0)

    def close(self) -> None:
        self.mm.close()


class SimSession:
    """The lock-step protocol of one simulator. ``log`` has ``info`` and ``warning`` (the
    node's logger); ``bad(topic, reason)`` reports a rejected message."""

    def __init__(self, world: GridWorld, obs_wire: WireFormat, log: RcutilsLogger,
                 bad: Callable[[str, str], None], *,
                 stage_names: list[str] | None = None, wait_for_command: bool = True,
                 buttons_live: bool = False, compiled: bool = True) -> None:
        self.world, self.gmap, self.obs_wire = world, world.map, obs_wire
        self.log, self.bad = log, bad
        self.stage_names = stage_names
        self.wait_for_command = wait_for_command
        self.read_action = ActionReader(self.gmap.width, self.gmap.height, world.n_indicators)
        self.lane = WorldStepLane(world, obs_wire) if compiled else None
        self.to_arm = False  # whether ``arm`` is due (the Python path made the last step)
        self.step_reward = world.cfg.step_reward
        self.state = WAITING_PEERS
        self.seq = -1  # sequence number of the last observation published
        self.next_episode = 0
        self.obs_bytes = b''  # the last observation
        self.pending: dict[int, Command] = {}  # teacher commands by episode
        self.hand: Command | None = None  # the latest episode -1 command not yet applied
        self.current = Command(-1, 0, buttons_live, 0, ())  # applied at the last start
        self.ret = 0.0
        self.ep_first_seq = 0
        self.ep_t0 = 0.0
        self.last_stats: dict | None = None
        self.t_sent = time.monotonic()  # when the last observation or statistics went out
        self.counts = {'actions': 0, 'steps': 0, 'episodes': 0, 'commands': 0,
                       'duplicate_actions': 0, 'stale_commands': 0, 'resent_observations': 0,
                       'resent_stats': 0, 'compiled_steps': 0}
        self.t_first_step: float | None = None
        self.t_last_step = 0.0
        # steps, time, process CPU, this thread's CPU at warm-up (step 1,000)
        self.t_warm: tuple[int, float, float, float] | None = None

    def resume(self, seq: int, episode: int, stats_out: bool) -> dict:
        """Go on from a saved place (``SimState.read``): the next observation is ``seq + 1``;
        the episode restarts from step 0 unless its statistics were out."""
        self.seq = seq
        self.next_episode = episode + 1 if stats_out else episode
        self.world.hidden_state().episode = self.next_episode - 1  # reset() counts on
        return {'last_seq': seq, 'episode': self.next_episode, 'cut_episode': not stats_out}

    def stage_name(self, stage: int) -> str:
        return str(stage) if self.stage_names is None else self.stage_names[stage]

    # -- episodes -----------------------------------------------------------------------------
    def peers_ready(self) -> list:
        """The learner (and whoever must subscribe first) is there: the first episode."""
        self.state = WAITING_COMMAND
        self.t_sent = time.monotonic()
        return self.try_start_episode()

    def try_start_episode(self) -> list:
        """Start the next episode if its command is here (or no command is needed)."""
        cmd = self.pending.pop(self.next_episode, None)
        if self.hand is not None:  # a command by hand wins at the next start
            cmd, self.hand = self.hand, None
        if cmd is None:
            if self.wait_for_command:
                if self.state != WAITING_COMMAND:
                    self.state = WAITING_COMMAND
                    self.t_sent = time.monotonic()
                return []
            cmd = self.current
        self.current = cmd
        p = self.world.reset(cmd.closed_mask, cmd.buttons_live)
        self.next_episode = p.episode + 1
        self.ret = 0.0
        self.ep_t0 = time.monotonic()
        self.state = RUNNING
        out = self._observation(p)
        self.ep_first_seq = self.seq
        self.to_arm = self.lane is not None
        return [out]

    def _observation(self, p: Percept) -> bytes:
        self.seq += 1
        self.obs_bytes = self.obs_wire.encode(observation_values(
            self.seq, self.current.stage, self.gmap.width, self.gmap.height, p))
        self.t_sent = time.monotonic()
        return self.obs_bytes

    def on_action(self, msg: bytes) -> list:
        """What one action's bytes make: the next observation, and at an episode's end its
        statistics (and the next episode's first observation, if its command is here)."""
        self.counts['actions'] += 1
        lane = self.lane
        if lane is not None and lane.armed:
            out = lane.step(msg)
            if out is not None:  # a step within the episode, made by the lane
                now = time.monotonic()
                if self.t_first_step is None:
                    self.t_first_step = now
                self.t_last_step = self.t_sent = now
                self.ret += self.step_reward
                n = self.counts['steps'] = self.counts['steps'] + 1
                self.counts['compiled_steps'] += 1
                if n == 1000:
                    self.t_warm = (n, now, time.process_time(), time.thread_time())
                self.obs_bytes = out
                return [out]
            self.settle()
        try:
            a = self.read_action(msg)
        except BadMessage as exc:
            self.bad('action', str(exc))
            return []
        if self.state != RUNNING or a.seq < self.seq:
            self.counts['duplicate_actions'] += 1  # an answer to a re-sent observation
            return []
        if a.seq > self.seq:
            self.bad('action', f'answers observation seq {a.seq}, but the last one sent is '
                     f'seq {self.seq}')
            return []
        h = self.world.hidden_state()
        if a.episode != h.episode or a.step != h.step:
            self.bad('action', f'is for episode {a.episode} step {a.step}, but the world is at '
                     f'episode {h.episode} step {h.step}')
            return []
        p = self.world.step(a.action, a.watch)
        now = time.monotonic()
        if self.t_first_step is None:
            self.t_first_step = now
        self.t_last_step = now
        self.ret += p.reward
        n = self.counts['steps'] = self.counts['steps'] + 1
        if n == 1000:
            self.t_warm = (n, now, time.process_time(), time.thread_time())
        out = [self._observation(p)]
        if p.episode_end:
            out += self._end_episode(p)
        else:
            self.to_arm = lane is not None
        return out

    def arm(self) -> None:
        """Hand the next steps to the compiled lane, after the node published what the Python
        path returned (its markers read the world: they would take it back at once)."""
        self.to_arm = False
        self.lane.arm(self.seq, self.current.stage)

    def settle(self) -> None:
        """Bring the world and ``seq`` up to date (the lane's steps), before reading them."""
        if self.lane is not None and self.lane.armed:
            self.seq = self.lane.take_back()

    def stop(self) -> None:
        self.settle()
        self.state = STOPPED

    def _end_episode(self, p: Percept) -> list:
        self.counts['episodes'] += 1
        cmd = self.current
        stats = {
            'episode': p.episode, 'stage': cmd.stage, 'steps': p.step, 'reward': self.ret,
            'success': p.reached_goal, 'capped': not p.reached_goal,
            'closed_doors': list(cmd.closed_doors), 'buttons_live': cmd.buttons_live,
            'seq_first': self.ep_first_seq, 'seq_last': self.seq,
            'wall_s': round(time.monotonic() - self.ep_t0, 6),
        }
        if self.stage_names is not None:
            stats['stage_name'] = self.stage_names[cmd.stage]
        self.last_stats = stats
        self.state = WAITING_COMMAND
        self.t_sent = time.monotonic()
        return [stats, *self.try_start_episode()]

    def on_command(self, msg: Int32MultiArray) -> list:
        """Queue a curriculum command (``msg.data`` as ``messages.encode_command`` makes it);
        what it starts, if the simulator waits for it."""
        self.counts['commands'] += 1
        n_stages = None if self.stage_names is None else len(self.stage_names)
        try:
            cmd = decode_command(msg, self.gmap.door_labels, n_stages)
        except BadMessage as exc:
            self.bad('command', str(exc))
            return []
        if cmd.episode == -1:
            self.hand = cmd
            live = 'live' if cmd.buttons_live else 'inert'
            self.log.info(f'command by hand: stage {cmd.stage}, closed doors '
                          f'{list(cmd.closed_doors) or "none"}, buttons {live}, from episode '
                          f'{self.next_episode}')
        elif cmd.episode < self.next_episode:
            self.counts['stale_commands'] += 1  # a repeat of one already applied
            return []
        elif len(self.pending) >= 100:
            self.bad('command', f'for episode {cmd.episode}: 100 commands already pending')
            return []
        else:
            self.pending[cmd.episode] = cmd
        return self.try_start_episode() if self.state == WAITING_COMMAND else []

    # -- waits --------------------------------------------------------------------------------
    def resend(self, now: float, timeout: float) -> list | None:
        """What to send again after ``timeout`` seconds without an answer (None: nothing is
        overdue): the last observation (the learner answers a repeat with its cached action),
        or, while the next command does not come, the last statistics (the teacher sends the
        command again; none before the first episode)."""
        if self.state == RUNNING and now - self.t_sent > timeout:
            self.settle()
            self.counts['resent_observations'] += 1
            self.t_sent = now
            return [self.obs_bytes]
        if self.state == WAITING_COMMAND and self.wait_for_command and now - self.t_sent > timeout:
            self.t_sent = now
            if self.last_stats is None:
                return []
            self.counts['resent_stats'] += 1
            return [self.last_stats]
        return None

    def speed(self) -> dict:
        """Speed and the last seq, for sim.json and the benches."""
        self.settle()
        n = self.counts['steps']
        span = (self.t_last_step - self.t_first_step) if self.t_first_step else 0.0
        warm = cpu = main_cpu = None
        if self.t_warm is not None and self.t_last_step > self.t_warm[1]:
            n0, t0, cpu0, main0 = self.t_warm
            warm = (n - n0) / (self.t_last_step - t0)
            cpu = (time.process_time() - cpu0) / (n - n0) * 1e6
            main_cpu = (time.thread_time() - main0) / (n - n0) * 1e6
        return {'last_seq': self.seq, 'stepping_wall_s': span,
                'steps_per_s': n / span if span > 0 else None,
                'steps_per_s_after_warmup': warm, 'cpu_us_per_step_after_warmup': cpu,
                'main_thread_cpu_us_per_step_after_warmup': main_cpu}
