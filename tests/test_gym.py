"""The Gymnasium environment (``prospective_repair.gym``): Gymnasium's own checker passes;
tabular Q-learning through it gives the core's episode rewards, steps and Q-table for the same
seed (flat-paper against the kernel and the plain reference, pi's xy learner on a close_door
stage against the kernel); the seed gives the core's indicator layout; a random policy runs on
any map (nine doors, no door); the observation holds percepts only; bad input is refused with a
message that names it; the README's example runs."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
import warnings

import gymnasium
from gymnasium.utils.env_checker import check_env
import numpy as np
import pytest

from prospective_repair.core.flat import run_flat_reference, run_flat_trial
from prospective_repair.core.gridmap import load_map, MapError
from prospective_repair.core.kernel import KernelWorld, run_episodes
from prospective_repair.core.qlearning import init_q, QLearner
from prospective_repair.core.seeding import TrialStreams
from prospective_repair.core.rules import pack_bits
from prospective_repair.core.world import draw_indicators, Watch
import prospective_repair.gym as pgym

from conftest import NINE_DOOR_MAP, PAPER_MAP, PYTHON, REPO_ROOT, TINY_MAP, TWO_DOOR_MAP


NO_DOOR_MAP = '#####\n#S.G#\n#####\n'


@pytest.fixture
def maps(tmp_path: Path) -> dict[str, Path]:
    out = {'paper': PAPER_MAP}
    for name, text in (('tiny', TINY_MAP), ('two_doors', TWO_DOOR_MAP),
                       ('nine_doors', NINE_DOOR_MAP), ('no_door', NO_DOOR_MAP)):
        out[name] = tmp_path / f'{name}.txt'
        out[name].write_text(text, encoding='utf-8')
    return out


def make(**kwargs) -> gymnasium.Env:
    return gymnasium.make(pgym.ENV_ID, **kwargs)


def test_import_registers_and_check_env_passes_in_every_render_mode():
    assert pgym.ENV_ID == 'prospective_repair/GridWorld-v0'
    assert pgym.ENV_ID in gymnasium.registry
    for mode in (None, 'ansi', 'rgb_array'):
        env = make(render_mode=mode)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            check_env(env.unwrapped)  # also makes and renders every declared render mode
        ours = [str(w.message) for w in caught if 'gymnasium' in w.filename]
        assert ours == [], ours
        env.close()


def q_through_env(env: gymnasium.Env, agent: QLearner, seed: int, episodes: int, state,
                  options: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tabular Q-learning (the core's QLearner) through the Gymnasium API only."""
    reward, steps = np.empty(episodes), np.empty(episodes, dtype=np.int64)
    for e in range(episodes):
        obs, info = env.reset(seed=seed if e == 0 else None, options=options)
        s, ret, done = state(obs), 0.0, False
        while not done:
            a = agent.act(s)
            obs, r, terminated, truncated, info = env.step(a)
            s2 = state(obs)
            agent.learn(s, a, r, s2, terminated)  # a capped (truncated) step bootstraps
            ret += r
            s, done = s2, terminated or truncated
        reward[e], steps[e] = ret, info['step']
    return reward, steps


@pytest.mark.parametrize('which,episodes', [('two_doors', 300), ('paper', 12)])
def test_flat_q_learning_through_the_env_equals_the_core(maps, cfg, which, episodes):
    """flat-paper's learner (state: x, y and the cell's indicator bits, all from the
    observation) on random-stage episodes: the same rewards, steps and Q-table as the core's
    compiled flat trial and its plain reference, seed for seed."""
    gmap = load_map(maps[which])
    seed, trial = 7, 2
    env = make(map=maps[which], trial=trial)
    k = env.unwrapped.n_indicators
    width = gmap.width

    def state(obs):
        x, y = obs['position']
        return (int(y) * width + int(x)) * (1 << k) + pack_bits(tuple(obs['indicators'].tolist()))

    agent = QLearner(gmap.n_cells << k, cfg.q_learning, TrialStreams.make(seed, trial).agent)
    reward, steps = q_through_env(env, agent, seed, episodes, state)
    kernel = run_flat_trial('flat-paper', gmap, cfg, seed, trial, episodes)
    assert np.array_equal(reward, kernel['reward'])  # exactly, float for float
    assert np.array_equal(steps, kernel['steps'])
    ref = run_flat_reference('flat-paper', gmap, cfg, seed, trial, episodes)
    assert np.array_equal(agent.q, ref['q'])
    if which == 'two_doors':  # (on the paper map the first episodes all hit the step cap)
        assert len(set(kernel['reward'].round(6))) > 3  # the episodes really differ


def test_xy_q_learning_on_a_close_door_stage_equals_the_kernel(maps, cfg):
    """pi's learner on (x, y) with door 1 closed and live buttons, set through reset options,
    against the compiled kernel on the same start masks."""
    gmap = load_map(maps['two_doors'])
    seed, episodes = 11, 200
    env = make(map=maps['two_doors'])
    width = gmap.width
    streams = TrialStreams.make(seed, 0)
    agent = QLearner(gmap.n_cells, cfg.q_learning, streams.agent)
    reward, steps = q_through_env(env, agent, seed, episodes,
                                  lambda o: int(o['position'][1]) * width + int(o['position'][0]),
                                  options={'closed_doors': [1], 'buttons_live': True})
    ref_streams = TrialStreams.make(seed, 0)
    layout = draw_indicators(gmap, ref_streams.layout, cfg.world.indicators_per_cell)
    kw = KernelWorld.build(gmap, layout, 'xy')
    q = init_q(kw.n_states, cfg.q_learning, ref_streams.agent)
    k_reward, k_steps, _ = run_episodes(kw, q, ref_streams.agent,
                                        np.full(episodes, 0b01, dtype=np.int64), True, cfg.world,
                                        cfg.q_learning)
    assert np.array_equal(reward, k_reward) and np.array_equal(steps, k_steps)
    assert np.array_equal(agent.q, q)


def test_the_seed_gives_the_cores_indicator_layout(maps, cfg):
    gmap = load_map(maps['paper'])
    env = make(map=maps['paper'], trial=3)
    env.reset(seed=5)
    want = draw_indicators(gmap, TrialStreams.make(5, 3).layout, cfg.world.indicators_per_cell)
    assert np.array_equal(env.unwrapped.world.indicator_doors, want)
    env.reset()  # the same trial goes on: same layout
    assert np.array_equal(env.unwrapped.world.indicator_doors, want)
    other = draw_indicators(gmap, TrialStreams.make(5, 4).layout, cfg.world.indicators_per_cell)
    assert not np.array_equal(want, other)
    # Without a seed, Gymnasium's entropy seed stands for one, and it can be replayed.
    free = make(map=maps['paper'])
    free.reset()
    s = free.unwrapped.np_random_seed
    again = make(map=maps['paper'])
    again.reset(seed=s)
    assert np.array_equal(free.unwrapped.world.indicator_doors,
                          again.unwrapped.world.indicator_doors)


@pytest.mark.parametrize('which', ['paper', 'tiny', 'two_doors', 'nine_doors', 'no_door'])
def test_a_random_policy_episode_runs_on_any_map(maps, which):
    env = make(map=maps[which], step_cap=400)
    space = env.observation_space
    obs, info = env.reset(seed=1)
    assert obs in space and info == {'episode': 0, 'step': 0}
    rng = np.random.default_rng(0)
    n, ret = 0, 0.0
    while True:
        obs, r, terminated, truncated, info = env.step(int(rng.integers(4)))
        n += 1
        ret += r
        assert obs in space and info['step'] == n
        assert r in (pytest.approx(-0.01), pytest.approx(0.99))
        if terminated or truncated:
            break
    assert n <= 400 and terminated != truncated
    assert truncated == (n == 400)
    with pytest.raises(RuntimeError, match='finished episode'):
        env.step(0)


def test_step_cap_truncates_and_the_goal_terminates(maps):
    env = make(map=maps['tiny'], step_cap=3)
    env.reset(seed=0)
    results = [env.step(1)[2:4] for _ in range(3)]  # down, down, down: no goal in 3 steps
    assert results == [(False, False), (False, False), (False, True)]
    env.reset()
    route = [1, 1, 3, 3, 3, 0]  # the 6-step shortest path of TINY_MAP
    env = make(map=maps['tiny'])
    env.reset(seed=0)
    for a in route:
        obs, r, terminated, truncated, _ = env.step(a)
    assert terminated and not truncated and r == pytest.approx(0.99)


def test_observation_is_percepts_only_and_reset_options_set_the_doors(maps):
    env = make(map=maps['two_doors'])
    obs, info = env.reset(seed=0, options={'closed_doors': [1, 2], 'buttons_live': False})
    assert set(obs) == {'position', 'indicators', 'bumped', 'watched'}
    assert set(info) == {'episode', 'step'}
    h = env.unwrapped.world.hidden_state()
    assert h.closed_mask == 0b11 and not h.buttons_live
    assert tuple(obs['position']) == (1, 1) and obs['watched'] == -1
    # Door 1 is at (4, 2): walk into it from (3, 2) and bump.
    for a in (1, 3, 3):
        obs, *_ = env.step(a)
    obs, *_ = env.step(3)
    assert obs['bumped'] == 1 and tuple(obs['position']) == (3, 2)
    # The indicator bits are the core's for that cell and door configuration.
    world = env.unwrapped.world
    cell = world.map.cell(3, 2)
    assert tuple(obs['indicators']) == tuple(
        (0b11 >> int(d)) & 1 for d in world.indicator_doors[cell])
    obs, _ = env.reset(options={'closed_doors': []})
    assert env.unwrapped.world.hidden_state().closed_mask == 0
    env.reset(options={'p_closed': 1.0})
    assert env.unwrapped.world.hidden_state().closed_mask == 0b11
    assert env.unwrapped.world.hidden_state().buttons_live  # the default: live


def test_watch_reads_one_indicator_and_ends_at_reset(maps):
    env = make(map=maps['two_doors'])
    env.reset(seed=0, options={'closed_doors': [2]})
    u = env.unwrapped
    u.set_watch(5, 2, 1)
    obs, *_ = env.step(0)
    assert obs['watched'] == u.world.read_indicator(Watch(5, 2, 1))
    u.set_watch(None)
    assert env.step(0)[0]['watched'] == -1
    u.set_watch(5, 2, 1)
    obs, _ = env.reset()
    assert obs['watched'] == -1 and u.watch is None
    for bad in ((11, 0, 0), (0, 5, 0), (0, 0, 3), (0, 0, -1)):
        with pytest.raises(ValueError, match='outside'):
            u.set_watch(*bad)


def test_render_modes(maps):
    env = make(map=maps['two_doors'], render_mode='ansi')
    env.reset(seed=0, options={'closed_doors': [1]})
    text = env.render()
    assert 'R' in text and '_' in text.splitlines()[2]  # door 2 open, door 1 closed
    assert '1' in text.splitlines()[2] and 'episode 0 step 0' in text
    env = make(map=maps['two_doors'], render_mode='rgb_array')
    env.reset(seed=0, options={'closed_doors': [1]})
    img = env.render()
    gmap = load_map(maps['two_doors'])
    px = pgym.env.CELL_PIXELS
    assert img.shape == (gmap.height * px, gmap.width * px, 3) and img.dtype == np.uint8
    assert tuple(img[2 * px + px // 2, 4 * px + px // 2]) == pgym.env._DOOR_CLOSED
    assert tuple(img[2 * px + px // 2, 7 * px + px // 2]) == pgym.env._DOOR_OPEN
    assert tuple(img[1 * px + px // 2, 1 * px + px // 2]) == pgym.env._ROBOT


def test_bad_input_is_refused_with_a_clear_message(maps, tmp_path):
    with pytest.raises(MapError, match='nope.txt: cannot read map'):
        make(map=tmp_path / 'nope.txt')
    (tmp_path / 'bad.txt').write_text('#S#\n#x#\n', encoding='utf-8')
    with pytest.raises(MapError, match=r'bad.txt:2:2: unknown character'):
        make(map=tmp_path / 'bad.txt')
    with pytest.warns(UserWarning, match='not in the possible render_modes'), \
            pytest.raises(ValueError, match="render_mode 'video' is not one of ansi, rgb_array"):
        make(render_mode='video')
    with pytest.raises(ValueError, match='trial'):
        make(trial=-1)
    with pytest.raises(ValueError, match='step_cap'):
        make(step_cap=0)
    env = make(map=maps['two_doors'])
    with pytest.raises(RuntimeError, match='before reset'):
        env.unwrapped.step(0)
    env.reset(seed=0)
    bad_options = [
        ({'doors': [1]}, "unknown reset option 'doors'"),
        ({'closed_doors': [3]}, 'unknown door 3 .doors on this map: 1, 2'),
        ({'closed_doors': [1, 1]}, 'door 1 listed twice'),
        ({'closed_doors': 1}, 'must be a list of door digits'),
        ({'closed_doors': '12'}, 'must be a list of door digits'),
        ({'closed_doors': [True]}, 'unknown door True'),
        ({'p_closed': 1.5}, r'p_closed must be a number in \[0, 1\]'),
        ({'p_closed': 'half'}, 'p_closed must be a number'),
        ({'buttons_live': 1}, 'buttons_live must be true or false'),
        ({'closed_doors': [1], 'p_closed': 0.5}, 'exclude each other'),
        (['closed_doors'], 'must be a dict'),
    ]
    for options, message in bad_options:
        before = env.unwrapped.world.hidden_state().episode
        with pytest.raises(ValueError, match=message):
            env.reset(options=options)
        assert env.unwrapped.world.hidden_state().episode == before  # nothing started
    for action in (4, -1, 1.5, True, 'up'):
        with pytest.raises(ValueError, match='is not one of 0..3'):
            env.unwrapped.step(action)


def test_the_gym_module_imports_no_rclpy():
    code = ('import sys, prospective_repair.gym; '
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([PYTHON, '-c', code], check=True, cwd=REPO_ROOT)


def test_the_readme_example_runs(tmp_path):
    """The README's drop-in-learner example, as printed there, on the paper map."""
    text = (REPO_ROOT / 'README.md').read_text(encoding='utf-8')
    m = re.search(r'<!-- gym-example -->\s*```python\n(.*?)```', text, re.S)
    assert m, 'README.md lost its marked Gymnasium example'
    out = subprocess.run([PYTHON, '-c', m.group(1)], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert 'episode' in out.stdout
