"""Fuzz of the constructor, `reset` and `step` arguments of airis.VecEnv and of the PettingZoo
env: sizes, dtypes, shapes, NaN/inf, wrong types, huge values. The interpreter must survive
every case (a crash, an abort or a kill is the failure), and every refusal must be a Python
exception that names the argument.

The cases run in a child interpreter (`python test_fuzz.py FIRST`), one after another, each
reported on stdout before the next starts; when the child dies, the parent records the case
that killed it and starts a new child at the next case. So a crash is observed, not fatal, and
a clean run costs one interpreter start."""

import math
import subprocess
import sys

import numpy as np

# What a refusal may raise: plain Python exceptions.
REFUSALS = (ValueError, TypeError, KeyError, MemoryError, OverflowError, RuntimeError)

N = 4
NAN, INF = float("nan"), float("inf")


def constructor_cases():
    """(name of the argument, kwargs of airis.VecEnv)."""
    out = []
    for v in [0, -1, 2**31, 2**40, 2**47, 2**62, 2**63, 2**64, 2**70, 10**30, 1.5, NAN, "8",
              None, True, [4], np.int64(-3), np.uint64(2**63), np.float32(4)]:
        out.append(("num_envs", dict(num_envs=v)))
    for v in [123, "/nonexistent/airis.toml", b"bytes", ["a"]]:
        out.append(("config", dict(num_envs=N, config=v)))
    for v in [{"scenario.e_mmax": NAN}, {"scenario.e_mmax": INF}, {"scenario.e_mmax": -INF},
              {"scenario.e_mmax": 1e300}, {"scenario.k": 10**20}, {"scenario.k": -1},
              {"scenario.k": 0}, {"": 1}, {"scenario": 1}, {"scenario.e_mmax": "x"},
              {"irs.phase_bits": 64}, {"irs.phase_bits": -1}, {1: 2}, "scenario.k=3", [1, 2]]:
        out.append(("set", dict(num_envs=N, set=v)))
    for v in ["", "tpu", None, 5, "CPU "]:
        out.append(("backend", dict(num_envs=N, backend=v)))
    for v in [-1, 2**64, 2**70, 1.5, "x", NAN, [1, 2]]:
        out.append(("seed", dict(num_envs=N, seed=v)))
    for name in ("e_mmax", "e_amax"):
        for v in [NAN, INF, -INF, 0, -1, 1e39, 1e300, [1, 2, 3], "abc", [[1, 2]],
                  [NAN] * N, [35000] * (N - 1) + [INF], np.zeros((N, 1)), {"a": 1}]:
            out.append((name, {"num_envs": N, name: v}))
    for v in [[], [np.zeros((0, 2))], [np.zeros((3, 3))], [np.full((2, 2), NAN)],
              [np.full((2, 2), INF)], [np.full((2, 2), 1e9)], [np.zeros((1000, 2))], "x",
              [np.zeros((2, 2, 2))], [[[1, 2], [3]]], [None], np.zeros((2, 2)), 5]:
        out.append(("layouts", dict(num_envs=N, layouts=v)))
    lay = [np.array([[10.0, 10.0]]), np.array([[20.0, -20.0]])]
    for v in [[0, 5, 0, 0], [-1, 0, 0, 0], np.array([2**63, 0, 0, 0], np.uint64), "ab",
              [0.5, 1, 0, 1], [0], np.zeros((N, 2), int), [NAN] * N, None]:
        out.append(("layout_index", dict(num_envs=N, layouts=lay, layout_index=v)))
    out.append(("layout_index", dict(num_envs=N, layout_index=[0] * N)))
    for name, vals in [("autoreset_mode", ["x", 3, None, "NEXT"]),
                       ("action_head", ["bogus", 3, None]), ("features", ["bogus", 3.0])]:
        for v in vals:
            out.append((name, {"num_envs": N, name: v}))
    return out


def good_actions():
    return {"option": np.ones(N, np.int64), "muav": np.zeros((N, 3), np.float32),
            "auav": np.zeros((N, 2), np.float32)}


def step_cases():
    """(name of the argument, actions for VecEnv(N).step)."""
    out = []
    opts = [np.ones(s, np.int64) for s in [(N, 1), (1, N), (), (0,), (N, 2), (N + 1,), (N, 1, 1)]]
    opts += [np.ones(N, t) for t in [np.int8, np.uint8, np.uint64, np.float16, np.complex64,
                                     np.bool_, object, str]]
    opts += [np.array([v] * N) for v in [-1, 3, 2**40, 2**63, NAN, INF, -INF, 1e30, 0.5, -0.0]]
    opts += [np.array([2**64 - 1] * N, np.uint64), [1] * N, 1, None, "1111", [[1]] * N,
             np.ones(2 * N, np.int64)[::2]]
    out += [("option", dict(good_actions(), option=o)) for o in opts]
    for name, w in (("muav", 3), ("auav", 2)):
        vals = [np.zeros(s, np.float32) for s in [(w, N), (N,), (N, w, 1), (0, w), (N, w + 1), ()]]
        vals += [np.zeros((N, w), t) for t in [np.float16, np.int32, np.complex64, np.bool_,
                                               object, str]]
        vals += [np.full((N, w), v, np.float32) for v in [NAN, INF, -INF, 3.4e38, -3.4e38]]
        vals += [np.full((N, w), 1e300), np.zeros((w, N), np.float32).T,
                 np.zeros((N, 2 * w), np.float32)[:, ::2], np.asfortranarray(np.ones((N, w))),
                 [[0.0] * w] * N, None, "x", 1.0]
        out += [(name, dict(good_actions(), **{name: v})) for v in vals]
    out += [("actions", a) for a in [None, [], (), 5, "option", np.zeros(3), {},
                                     {"option": 1}, dict(good_actions(), extra=1),
                                     {1: 2, 3: 4, 5: 6}, [("option", 1)]]]
    return out


def reset_cases():
    """(name of the argument, kwargs of VecEnv(N).reset)."""
    out = [("seed", dict(seed=v)) for v in [-1, 2**64, "x", [1, 2], np.array([]), NAN]]
    for m in [[True] * N, np.ones(N - 1, bool), np.ones(N, int), np.ones((N, 1), bool),
              np.array([None] * N), "x", 1]:
        out.append(("reset_mask", dict(options={"reset_mask": m})))
    out += [("options", dict(options=v)) for v in ["x", 5, [1]]]
    return out


def pettingzoo_cases():
    """(name of the argument, actions for parallel_env().step)."""
    return [("actions", a) for a in [
        None, {}, {"muav": 3, "auav": [0, 0]},
        {"muav": {"option": 5, "action": [0, 0, 0]}, "auav": [0, 0]},
        {"muav": {"option": NAN, "action": [0, 0, 0]}, "auav": [0, 0]},
        {"muav": {"option": 1, "action": [0, 0]}, "auav": [0, 0]},
        {"muav": {"option": 1, "action": [NAN, INF, -INF]}, "auav": [1e300, 0]},
        {"muav": {"option": 1, "action": "abc"}, "auav": [0, 0]},
        {"muav": {"option": [1, 1], "action": [0, 0, 0]}, "auav": [0, 0]},
        {"muav": {"option": 1}, "auav": [0, 0]},
    ]]


def all_cases():
    return ([("new",) + c for c in constructor_cases()] + [("step",) + c for c in step_cases()]
            + [("reset",) + c for c in reset_cases()] + [("pz",) + c for c in pettingzoo_cases()])


def names(arg):
    """What a message may call the argument."""
    return {"actions": ["actions", "option", "muav", "auav", "agent"],
            "set": ["set", "scenario", "irs", "key"],
            "reset_mask": ["reset_mask", "options"]}.get(arg, [arg])


def run_case(kind, arg, value):
    import os

    import airis
    from airis.pettingzoo import parallel_env

    if os.environ.get("AIRIS_FUZZ_ABORT") == repr((kind, arg, value)):
        os.abort()  # the harness's own check: a death is observed and the run goes on
    if kind == "new":
        airis.VecEnv(**value)
    elif kind == "step":
        env = airis.VecEnv(N)
        env.reset()
        env.step(value)
        env.step(good_actions())
    elif kind == "reset":
        env = airis.VecEnv(N, autoreset_mode="disabled")
        env.reset(**value)
        env.step(good_actions())
    else:
        env = parallel_env()
        env.reset(seed=0)
        env.step(value)


def child(first):
    cases = all_cases()
    for i in range(first, len(cases)):
        kind, arg, value = cases[i]
        print(f"start {i}", flush=True)
        try:
            run_case(kind, arg, value)
            print(f"ok {i}", flush=True)
        except REFUSALS as e:
            msg = str(e).replace("\n", " ")
            print(f"refused {i} {type(e).__name__} {msg}", flush=True)
        except Exception as e:  # another exception type: reported, a failure of the test
            print(f"other {i} {type(e).__name__} {str(e)[:200]}", flush=True)


def fuzz(env=None):
    """Runs every case in child interpreters: (deaths, other exceptions, unnamed refusals,
    {case: outcome})."""
    cases = all_cases()
    deaths, other, unnamed, done = [], [], [], {}
    first = 0
    while first < len(cases):
        p = subprocess.run([sys.executable, __file__, str(first)], capture_output=True, text=True,
                           timeout=600, env=env)
        last = first
        for line in p.stdout.splitlines():
            word, i, *rest = line.split(" ", 2) + [""]
            i = int(i)
            if word == "start":
                last = i
                continue
            done[i] = word
            if word == "other":
                other.append((cases[i][:2], rest[0]))
            if word == "refused":
                kind, arg = cases[i][:2]
                if not any(n in rest[0] for n in names(arg)):
                    unnamed.append((kind, arg, rest[0][:160]))
        if last in done:
            if p.returncode != 0:  # died after its last case (at exit)
                deaths.append(("exit", p.returncode, p.stderr[-300:]))
            break
        deaths.append((last, cases[last][:2], repr(cases[last][2])[:80], p.returncode,
                       p.stderr[-300:]))
        done[last] = "death"
        first = last + 1
    assert len(done) == len(cases), f"{len(cases) - len(done)} cases never ran"
    return deaths, other, unnamed, done


def test_fuzz_zero_interpreter_deaths_and_every_refusal_names_its_argument():
    deaths, other, unnamed, done = fuzz()
    assert not deaths, f"{len(deaths)} interpreter deaths: {deaths}"
    assert not other, f"exceptions that are not plain refusals: {other}"
    assert not unnamed, f"refusals that do not name their argument: {unnamed}"
    refused = sum(v == "refused" for v in done.values())
    # Most cases are bad input; a fuzz whose cases all pass tests nothing.
    assert refused >= 0.6 * len(done), (refused, len(done))


def test_the_fuzz_harness_observes_a_death_and_goes_on():
    import os

    cases = all_cases()
    k = len(cases) // 2
    deaths, _, _, done = fuzz(dict(os.environ, AIRIS_FUZZ_ABORT=repr(cases[k])))
    assert [d[0] for d in deaths] == [k] and deaths[0][3] == -6  # SIGABRT
    assert done[k] == "death" and len(done) == len(cases)


if __name__ == "__main__":
    child(int(sys.argv[1]))
