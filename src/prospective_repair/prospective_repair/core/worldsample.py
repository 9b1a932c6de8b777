"""Worlds nobody has seen: generator parameters drawn at random from a seed, for a held-out check
of the learner (``prospective-worlds sample``, ``launch_scripts/unseen_worlds.sh``).

The committed suite (``config/maps/suite/``) is fixed, and the learner's rules were judged on it,
so how well the learner does there may partly reflect that choice. A sample is drawn afresh: the
number of doors (1 to ``max_doors``), the nesting depth (0-2), the doors on the path, parallel
routes, where the buttons go, the rooms and the size (now and then a corridor three cells high)
all come from the seed. A draw that the generator cannot make (``GenerationError``) is replaced by
the next draw. The sample is written as a recipe of the suite's format, so
``prospective-worlds suite --recipe DIR/recipe.yaml`` makes the same bytes again.
"""

from __future__ import annotations

from dataclasses import asdict
import math

import numpy as np
import yaml

from .worldgen import (BUTTON_MODES, GenerationError, generate_world, MAX_DEPTH, max_rooms,
                       MAX_SIZE, World, WorldParams, WorldParamsError)
from .worldsuite import SuiteEntry

MAX_DRAWS_PER_WORLD = 20  # draws tried per world wanted before the sample gives up
CORRIDOR_SHARE = 0.15  # draws that are a corridor of rooms in a row, three cells high
LARGEST = 40  # the longest side drawn (the learner is tabular); a layout too small for its
# rooms grows past it


def draw_params(rng: np.random.Generator, max_doors: int) -> WorldParams:
    """One set of generator parameters, valid for ``WorldParams.resolved``."""
    doors = int(rng.integers(1, max_doors + 1))
    depth = int(rng.integers(0, min(MAX_DEPTH, doors - 1) + 1))
    on_path = max(1, doors - depth - int(rng.integers(0, 3)))
    loops = int(rng.choice([0, 0, 1, 2]))
    buttons = str(rng.choice(BUTTON_MODES, p=[0.5, 0.3, 0.2]))
    rooms = max(on_path + 1 + depth, doors + 1 - loops) + int(rng.integers(0, 3))
    if rng.random() < CORRIDOR_SHARE:
        width, height = min(MAX_SIZE, 3 * rooms + 2), 5
    else:
        area = rooms * rng.uniform(18.0, 36.0)  # floor cells per room
        aspect = rng.uniform(1.0, 2.0)
        width = int(np.clip(round(math.sqrt(area * aspect)) + 2, 8, LARGEST))
        height = int(np.clip(round(math.sqrt(area / aspect)) + 2, 6, LARGEST))
    while max_rooms(width, height) < rooms and width < MAX_SIZE:
        width, height = width + 1, min(MAX_SIZE, height + 1)
    return WorldParams(width=width, height=height, rooms=rooms, doors=doors, depth=depth,
                       doors_on_path=on_path, loops=loops, buttons=buttons).resolved()


def sample_worlds(count: int, seed: int, max_doors: int = 9
                  ) -> tuple[list[SuiteEntry], list[World], int]:
    """``count`` worlds drawn from ``seed``: their recipe entries, the worlds, and how many
    draws the generator could not make. Raise ValueError for bad arguments, GenerationError
    if too many draws fail."""
    if count < 1:
        raise WorldParamsError(f'count {count}: must be at least 1')
    if not 1 <= max_doors <= 9:
        raise WorldParamsError(f'max_doors {max_doors}: must be 1..9')
    if seed < 0:
        raise WorldParamsError(f'seed {seed}: must be an integer >= 0')
    rng = np.random.default_rng(seed)
    entries, worlds, failed = [], [], 0
    while len(worlds) < count:
        params = draw_params(rng, max_doors)
        world_seed = int(rng.integers(0, 2**31))
        try:
            world = generate_world(params, world_seed)
        except GenerationError:  # (no candidate passed the checks: the next draw)
            failed += 1
            if failed > MAX_DRAWS_PER_WORLD * count:
                raise GenerationError(f'{failed} draws of seed {seed} made no world') from None
            continue
        name = f'u{len(worlds) + 1:02d}_d{params.doors}_k{params.depth}'
        entries.append(SuiteEntry(name, world_seed, params))
        worlds.append(world)
    return entries, worlds, failed


def recipe_text(entries: list[SuiteEntry], command: str) -> str:
    """The sample as a recipe of the suite's format, with the command that drew it."""
    maps = [{'name': e.name, 'seed': e.seed,
             **{k: v for k, v in asdict(e.params).items() if k != 'tries'}}
            for e in entries]
    head = (f'# Worlds drawn at random by\n#   {command}\n# Make the same files again with\n'
            f'#   prospective-worlds suite --recipe THIS_FILE --out DIR\n')
    return head + yaml.safe_dump({'maps': maps}, sort_keys=False, default_flow_style=None,
                                 width=200)
