"""env-steps/s of airis.VecEnv.step from Python, against the Rust batch, in one run.

For each N: VecEnv.step with random actions made in numpy every step ("python, numpy
actions"), VecEnv.step alone on pre-drawn actions ("python, step only"), and the Rust CLI's
`airis bench` on the same machine ("rust, random + step" and "rust, step only"). The runs
alternate (python, rust, python, rust, ...) and each figure is the median of the repeats, so
a load that comes and goes hits both alike.

    python bench/python_step.py [--airis target/release/airis] [--envs 4096 65536] [--json OUT]
"""

import argparse
import json
import os
import pathlib
import platform
import subprocess
import tempfile
import time

import numpy as np

import airis

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def python_rates(n: int, steps: int, irs_bits: int, backend: str) -> tuple[float, float]:
    """(numpy actions + step, step alone) env-steps/s of VecEnv."""
    env = airis.VecEnv(n, set={"irs.phase_bits": irs_bits}, backend=backend)
    obs, _ = env.reset()  # the env's buffer: every step rewrites it in place
    rng = np.random.default_rng(0)
    e_th, em_max = env.e_th, env.e_mmax

    def draw():
        # The Rust random baseline's options (src/policy/random.rs): CHARGE or COMM at even
        # odds, any of the three once E_M <= E_th. The option mix sets the work per slot.
        pick = rng.random(n, dtype=np.float32)
        late = obs[:, 8] * em_max <= e_th
        option = np.where(late, np.minimum(pick * 3, 2).astype(np.uint32), (pick >= 0.5).astype(np.uint32))
        return {
            "option": option,
            "muav": rng.random((n, 3), dtype=np.float32) * 2 - 1,
            "auav": rng.random((n, 2), dtype=np.float32) * 2 - 1,
        }

    for _ in range(5):  # warm-up: page in the buffers, start the thread pool
        env.step(draw())
    t = time.perf_counter()
    for _ in range(steps):
        env.step(draw())
    with_actions = n * steps / (time.perf_counter() - t)
    fixed = [draw() for _ in range(4)]
    t = time.perf_counter()
    for k in range(steps):
        env.step(fixed[k % 4])
    alone = n * steps / (time.perf_counter() - t)
    return with_actions, alone


def rust_rates(bin: str, n: int, steps: int, irs_bits: int, backend: str) -> tuple[float, float]:
    """(random + step, step alone) env-steps/s of `airis bench`."""
    r = subprocess.run(
        [bin, "bench", "--backend", backend, "--envs", str(n), "--irs-bits", str(irs_bits),
         "--steps", str(steps), "--json"],
        capture_output=True, text=True, check=True,
    )
    j = json.loads(r.stdout)
    return j["full_env_steps_per_s"], j["step_env_steps_per_s"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--airis", default=str(ROOT / "target" / "release" / "airis"))
    p.add_argument("--envs", type=int, nargs="+", default=[4096, 65536])
    p.add_argument("--irs-bits", type=int, nargs="+", default=[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--env-steps", type=float, default=6e6, help="env steps per timed run")
    p.add_argument("--backend", default="cpu")
    p.add_argument("--json", help="also write the rows here")
    a = p.parse_args()

    rows = []
    for bits in a.irs_bits:
        for n in a.envs:
            steps = max(20, int(a.env_steps / n / (8 if bits else 1)))
            py, rs = [], []
            for _ in range(a.repeats):
                py.append(python_rates(n, steps, bits, a.backend))
                rs.append(rust_rates(a.airis, n, steps, bits, a.backend))
            med = lambda xs, k: float(np.median([x[k] for x in xs]))
            row = {
                "envs": n, "irs_bits": bits, "steps": steps, "repeats": a.repeats,
                "python_numpy_actions": med(py, 0), "python_step_only": med(py, 1),
                "rust_random_and_step": med(rs, 0), "rust_step_only": med(rs, 1),
            }
            row["ratio_python_vs_rust_random"] = row["python_numpy_actions"] / row["rust_random_and_step"]
            row["ratio_python_vs_rust_step"] = row["python_step_only"] / row["rust_step_only"]
            rows.append(row)

    cpu = cpu_model()
    threads = os.cpu_count()
    print(f"CPU: {cpu}, {threads} logical CPUs; backend {a.backend}; median of {a.repeats} alternating repeats\n")
    print("| N | IRS | python: numpy actions + step | rust: random + step | ratio | python: step only | rust: step only | ratio |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        irs = "closed form" if r["irs_bits"] == 0 else f"{r['irs_bits']}-bit"
        print(f"| {r['envs']} | {irs} | {r['python_numpy_actions']:.3e} | {r['rust_random_and_step']:.3e} | "
              f"{r['ratio_python_vs_rust_random']:.0%} | {r['python_step_only']:.3e} | {r['rust_step_only']:.3e} | "
              f"{r['ratio_python_vs_rust_step']:.0%} |")
    if a.json:
        out = {"cpu": cpu, "logical_cpus": threads, "backend": a.backend, "rows": rows}
        path = pathlib.Path(a.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
            json.dump(out, f, indent=1)
        os.replace(f.name, path)  # atomic: a half-written file never replaces a good one


if __name__ == "__main__":
    main()
