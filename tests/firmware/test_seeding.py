"""The firmware's generator (main.c: xorshift64 seeded from rand_hard() bytes and kilo_uid):
an exact Python model checked against the host build, and the number of distinct streams of
a swarm of 40 against kilolib's one-byte ``rand_seed(rand_hard())``."""

from __future__ import annotations

import math
import re

import numpy as np

from kilo_env.firmware.build import run_firmware_host
from kilo_env.firmware.export import C_DIR
from kilo_env.firmware.robot import script_text
from tests.firmware.conftest import need_host

M64 = (1 << 64) - 1
SWARM = 40


def _define(name: str) -> int:
    text = (C_DIR / "main.c").read_text()
    return int(re.search(rf"#define {name} (0x[0-9A-Fa-f]+|\d+)u?", text).group(1), 0)


HARD_BYTES = _define("SEED_HARD_BYTES")
MARK = _define("SEED_MARK")


def seed_state(hard, uid: int) -> int:
    """main.c's ``seed_state``: the bytes, the mark and the uid packed, splitmix64-finalised."""
    z = (MARK << 16) | uid
    for k, b in enumerate(hard[:HARD_BYTES]):
        z |= b << (24 + 8 * k)
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


def draws(state: int, n: int) -> list[int]:
    """main.c's ``draw16``, ``n`` times: the top 16 bits of each xorshift64 state."""
    out = []
    for _ in range(n):
        state ^= (state << 13) & M64
        state ^= state >> 7
        state ^= (state << 17) & M64
        out.append(state >> 48)
    return out


def kilolib_streams(seed: int, n: int) -> list[int]:
    """kilolib's ``rand_soft`` after ``rand_seed(seed)`` at boot (8-bit seed, the counter at
    0), as main.c used to take its 16-bit draws: two bytes each."""
    s, acc, out = seed, 0, []
    for _ in range(2 * n):
        s ^= (s << 3) & 0xFF
        s ^= s >> 5
        s ^= acc >> 2
        acc = (acc + 1) & 0xFF
        out.append(s)
    return [(out[2 * k] << 8) | out[2 * k + 1] for k in range(n)]


def _birthday(k: int, space: float) -> float:
    """Exact probability that ``k`` uniform draws from ``space`` values are not all distinct."""
    return -math.expm1(sum(math.log1p(-i / space) for i in range(k)))


def test_the_host_firmware_draws_what_the_model_says(paper_project):
    need_host()
    rng = np.random.default_rng(0)
    steps = [(500, [])] * 4
    for uid, hard in ((1, [0] * 5), (7, [255, 1, 2, 3, 4]), (65535, rng.integers(0, 256, 5))):
        hard = [int(b) for b in hard]
        trace = run_firmware_host(paper_project.out, script_text(uid, 480, steps, hard=hard))
        got = np.concatenate([st["u"] for st in trace]).tolist()
        assert got == draws(seed_state(hard, uid), len(got)), (uid, hard)
    # without scripted bytes the host's rand_hard() is 42 every time
    trace = run_firmware_host(paper_project.out, script_text(3, 480, steps[:1]))
    assert trace[0]["u"].tolist() == draws(seed_state([42] * HARD_BYTES, 3), 3)


def test_a_swarm_of_40_gets_40_streams_on_the_host(paper_project):
    need_host()
    rng = np.random.default_rng(1)
    steps = [(500, [])] * 2
    firsts = set()
    for uid in range(1, SWARM + 1):  # random hardware bytes, distinct uids
        hard = [int(b) for b in rng.integers(0, 256, HARD_BYTES)]
        trace = run_firmware_host(paper_project.out, script_text(uid, 480, steps, hard=hard))
        firsts.add(tuple(np.concatenate([st["u"] for st in trace]).tolist()))
    assert len(firsts) == SWARM
    same_hard = set()
    for uid in range(1, SWARM + 1):  # the same bytes (a stuck rand_hard): the uid separates
        trace = run_firmware_host(paper_project.out, script_text(uid, 480, steps[:1]))
        same_hard.add(tuple(trace[0]["u"].tolist()))
    assert len(same_hard) == SWARM


def test_distinct_seeds_give_distinct_nonzero_states():
    rng = np.random.default_rng(2)
    seen = {}
    for _ in range(20_000):
        hard = tuple(int(b) for b in rng.integers(0, 256, HARD_BYTES))
        uid = int(rng.integers(0, 4))  # few uids: uncalibrated robots share them
        s = seed_state(hard, uid)
        assert s != 0
        assert seen.setdefault(s, (hard, uid)) == (hard, uid)
    assert seed_state([0] * HARD_BYTES, 0) != 0  # the mark: never the xorshift fixed point
    assert len({seed_state([9] * HARD_BYTES, uid) for uid in range(1 << 16)}) == 1 << 16


def test_collision_numbers_for_a_swarm_of_40():
    """kilolib's one-byte seed: 256 streams, a shared one in 96 % of swarms of 40; the new
    seed: 2^40 states per uid (birthday bound 7e-10 for 40 robots of one uid), none shared
    between distinct uids. Measured over 2000 seeded swarms as well."""
    old_streams = {tuple(kilolib_streams(s, 4)) for s in range(256)}
    assert len(old_streams) == 256  # all a boot-time seed can reach
    p_old = _birthday(SWARM, 256)
    shared_old = SWARM - 256 * (1 - (255 / 256) ** SWARM)  # expected robots not alone
    p_new = _birthday(SWARM, 2.0 ** (8 * HARD_BYTES))
    assert 0.95 < p_old < 0.97 and 2.5 < shared_old < 3.0
    assert p_new < 1e-9 and p_new <= SWARM * (SWARM - 1) / 2 / 2.0 ** (8 * HARD_BYTES)
    rng = np.random.default_rng(3)
    old_hits = new_hits = 0
    old_shared = []
    for _ in range(2000):
        hard = rng.integers(0, 256, (SWARM, HARD_BYTES))
        old = [tuple(kilolib_streams(int(h[0]), 2)) for h in hard]
        new = [seed_state([int(b) for b in h], 0) for h in hard]  # one uid: the worst case
        old_hits += len(set(old)) < SWARM
        new_hits += len(set(new)) < SWARM
        old_shared.append(SWARM - len(set(old)))
    print(f"kilolib rand_seed: 256 streams; P(shared stream in 40) = {p_old:.3f} "
          f"(measured {old_hits / 2000:.3f}), robots beyond distinct streams "
          f"{np.mean(old_shared):.2f}; main.c: 2^{8 * HARD_BYTES} states per uid, "
          f"P = {p_new:.2e} (measured {new_hits} of 2000)")
    assert 0.93 < old_hits / 2000 < 0.99 and new_hits == 0
