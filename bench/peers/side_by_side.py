"""airis and its peers side by side in one run: env-steps/s and the ratios airis / peer.

    nice -n 5 python bench/peers/side_by_side.py [--quick] [--airis target/release/airis]
                                                 [--json OUT] [--envs 4096,65536] [--bits 0,2]

Rows, for each N and IRS mode (closed form, 2-bit explicit):
- airis CLI: `airis bench --backend cpu --threads T --envs N --irs-bits B --json` (the Rust
  batch; `step_env_steps_per_s` = step only, `full_env_steps_per_s` = its random policy + step);
- airis VecEnv: `airis.VecEnv.step` from Python, random actions drawn in NumPy every step
  (issue #11's measurement); step = time inside `VecEnv.step` only. Like for like with the Rust
  batch, which auto-resets in the step that ends an episode and writes into its own buffers:
  `autoreset_mode="same_step", copy=False`; the row "defaults" is what `airis.VecEnv(n)` gives
  (NEXT_STEP, as Gymnasium; copies of everything it returns, as Gymnasium);
- NumPy port (`step_numpy.py`): the same loop; step = time inside `NumpyEnv.step`;
- JAX port (`step_jax.py`): jit of `lax.scan` over chunks of slots; random + step draws the
  uniforms with jax.random inside the scan, step scans over pre-drawn uniforms.

All use the random policy of src/policy/random.rs (a random allowed option, TERM only once
E_M <= E_th; uniform actor outputs). Each measurement: warm-up excluded (and JIT compile), then
`--reps` repetitions of about `--seconds` each, interleaved across the rows so that a change in
the machine's load hits all of them alike; the table gives the median. "cores" is the CPU time
of the measured process per wall second (how many of the machine's cores the row kept busy);
"others" is the rest of the machine's busy cores during the block (/proc/stat), i.e. the load
from other processes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def _parse():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--airis", default=str(REPO / "target" / "release" / "airis"),
                    help="path of the airis binary")
    ap.add_argument("--envs", default="4096,65536")
    ap.add_argument("--bits", default="0,2")
    ap.add_argument("--threads", type=int, default=2,
                    help="threads for airis (CLI --threads, RAYON_NUM_THREADS for VecEnv)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.0, help="target seconds per repetition")
    ap.add_argument("--quick", action="store_true", help="about a minute: 2 reps of ~0.2 s")
    ap.add_argument("--json", type=Path, help="write the table as JSON here")
    ap.add_argument("--no-jax", action="store_true")
    ap.add_argument("--kernels", default="",
                    help="extra airis CLI rows with these CPU kernels, e.g. avx2,portable "
                         "(the first row always runs the default, named in its backend field)")
    return ap.parse_args()


ARGS = _parse() if __name__ == "__main__" else None
if ARGS is not None:
    # Before numpy/jax/airis load: one thread setting for every row.
    os.environ.setdefault("RAYON_NUM_THREADS", str(ARGS.threads))
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")  # NumPy's elementwise ufuncs are single-threaded anyway

import numpy as np  # noqa: E402

sys.path.insert(0, str(HERE))
from model import Model  # noqa: E402
from step_numpy import NumpyEnv, random_policy  # noqa: E402


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _proc_stat():
    """(busy, total) jiffies of the whole machine."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


def _self_cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime + c.ru_utime + c.ru_stime


class Meter:
    """One repetition's wall time and the CPU time this process (and its children) used."""

    def __enter__(self):
        self.c0, self.t0 = _self_cpu(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.cores = (_self_cpu() - self.c0) / max(self.wall, 1e-9)


# ---- the rows ----------------------------------------------------------------------------------
class CliRow:
    """`airis bench`; `kernel` None = the default kernel (what users get)."""

    def __init__(self, n, bits, seconds, threads, path, kernel=None):
        self.n, self.bits, self.threads, self.path = n, bits, threads, path
        self.kernel = kernel
        self.name = "airis CLI (Rust batch)" + (f", {kernel} kernel" if kernel else "")
        r = self._run(20)  # calibration (and page-in of the binary)
        self.steps = max(20, int(seconds * r["full_env_steps_per_s"] / n))

    def _run(self, steps):
        cmd = [self.path, "bench", "--backend", "cpu", "--threads", str(self.threads),
               "--envs", str(self.n), "--irs-bits", str(self.bits), "--steps", str(steps),
               "--json"] + (["--kernel", self.kernel] if self.kernel else [])
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {p.stderr.strip()}")
        return json.loads(p.stdout)

    def rep(self):
        with Meter() as m:
            r = self._run(self.steps)
        # The CLI times its own loop (warm-up of 10 steps excluded); cores include its set-up.
        return dict(step=r["step_env_steps_per_s"], full=r["full_env_steps_per_s"],
                    cores=m.cores, mix=r.get("option_mix"), backend=r.get("backend"))


class PyLoopRow:
    """A Python loop: numpy draws six uniforms per env, the random policy maps them, `step`."""

    def __init__(self, n, seconds, make, em_of, prep, step, name):
        self.n, self.name = n, name
        self.make, self.em_of, self.prep, self.step = make, em_of, prep, step
        self.obj, self.c = make()
        self.rng = np.random.default_rng(1)
        self.k = 5
        self._loop(5)  # warm-up
        t = time.perf_counter()
        self._loop(5)
        rate = 5 * n / (time.perf_counter() - t)
        self.k = max(5, int(seconds * rate / n))

    def _loop(self, k):
        n, rng, c, obj = self.n, self.rng, self.c, self.obj
        step_s = 0.0
        for _ in range(k):
            u = rng.random((n, 6), dtype=np.float32)
            args = self.prep(*random_policy(c, self.em_of(obj), u))
            t = time.perf_counter()
            self.step(obj, *args)
            step_s += time.perf_counter() - t
        return step_s

    def rep(self):
        with Meter() as m:
            step_s = self._loop(self.k)
        work = self.k * self.n
        return dict(step=work / step_s, full=work / m.wall, cores=m.cores)


def vecenv_row(n, bits, seconds, defaults=False):
    import airis
    e_mmax = [None]
    kw = {} if defaults else dict(autoreset_mode="same_step", copy=False)

    def make():
        env = airis.VecEnv(n, set={"irs.phase_bits": bits}, physical_actions=True, seed=0, **kw)
        env.reset()
        model = Model.from_toml(env.config_toml)
        e_mmax[0] = np.float32(model.e_mmax)
        return env, model.c

    def em_of(env):  # the TERM mask of the random policy reads E_M, here through obs[:, 8]
        return env._views["obs"][:, 8] * e_mmax[0]

    def prep(opt, act):  # the action dict VecEnv takes, made outside the step timer
        return ({"option": opt.astype(np.uint32), "muav": np.ascontiguousarray(act[:, :3]),
                 "auav": np.ascontiguousarray(act[:, 3:])},)

    row = PyLoopRow(n, seconds, make, em_of, prep, lambda e, d: e.step(d),
                    "airis VecEnv (Python)" + (", defaults (NEXT_STEP, copies)" if defaults else ""))
    row.backend = row.obj.backend
    return row


def numpy_row(n, bits, seconds):
    def make():
        model = Model.from_sets({"irs.phase_bits": bits})
        return NumpyEnv(model, n), model.c

    return PyLoopRow(n, seconds, make, lambda e: e.em, lambda o, a: (o, a),
                     lambda e, o, a: e.step(o, a), "NumPy port")


class JaxRow:
    name = "JAX port (jit + scan)"
    CHUNK = 25  # slots per jitted scan call

    def __init__(self, n, bits, seconds):
        import jax
        from step_jax import JaxPort
        self.jax = jax
        port = JaxPort(Model.from_sets({"irs.phase_bits": bits}))
        self.n = n
        self.p = port.params(n)
        self.s = port.initial(self.p)
        self.out = port.empty_out(self.p, self.s)
        self.key = jax.random.key(0)
        self.full = port.make_run_full(self.CHUNK)
        self.steps = port.make_run_steps()
        self.us = jax.random.uniform(jax.random.key(1), (self.CHUNK, n, 6))
        t = time.perf_counter()
        self._full(1)  # compile + warm-up
        self._steps(1)
        self.compile_s = time.perf_counter() - t
        t = time.perf_counter()
        self._full(1)
        rate = self.CHUNK * n / (time.perf_counter() - t)
        self.calls = max(1, int(seconds * rate / (self.CHUNK * n)))

    def _full(self, calls):
        for _ in range(calls):
            self.s, self.out, self.key = self.full(self.p, self.s, self.out, self.key)
        self.jax.block_until_ready(self.out)

    def _steps(self, calls):
        for _ in range(calls):
            self.s, self.out = self.steps(self.p, self.s, self.out, self.us)
        self.jax.block_until_ready(self.out)

    def rep(self):
        work = self.calls * self.CHUNK * self.n
        with Meter() as m1:
            self._steps(self.calls)
        with Meter() as m2:
            self._full(self.calls)
        return dict(step=work / m1.wall, full=work / m2.wall,
                    cores=(m1.cores * m1.wall + m2.cores * m2.wall) / (m1.wall + m2.wall))


# ---- the run -------------------------------------------------------------------------------------
def run(a):
    reps, seconds = (2, 0.2) if a.quick else (a.reps, a.seconds)
    meta = dict(cpu=cpu_model(), nproc=os.cpu_count(), python=platform.python_version(),
                numpy=np.__version__, reps=reps, seconds_per_rep=seconds,
                loadavg_start=os.getloadavg(), airis_binary=a.airis,
                threads=dict(airis_cli=a.threads, vecenv=os.environ.get("RAYON_NUM_THREADS"),
                             numpy="1 (ufuncs are single-threaded)",
                             jax="XLA CPU default (its own thread pool over all cores)"))
    if not a.no_jax:
        import jax
        meta["jax"] = jax.__version__
        meta["jax_devices"] = [str(d) for d in jax.devices()]
    rows = []
    t_all = time.perf_counter()
    for n in [int(x) for x in a.envs.split(",")]:
        for bits in [int(x) for x in a.bits.split(",")]:
            b0, c0, w0 = *_proc_stat(), time.perf_counter()
            me0 = _self_cpu()
            impls = [CliRow(n, bits, seconds, a.threads, a.airis)]
            impls += [CliRow(n, bits, seconds, a.threads, a.airis, k) for k in a.kernels]
            impls += [vecenv_row(n, bits, seconds), vecenv_row(n, bits, seconds, defaults=True),
                      numpy_row(n, bits, seconds)]
            if not a.no_jax:
                impls.append(JaxRow(n, bits, seconds))
            got = {r.name: [] for r in impls}
            for _ in range(reps):
                for r in impls:
                    got[r.name].append(r.rep())
            b1, c1, w1 = *_proc_stat(), time.perf_counter()
            hz = os.sysconf("SC_CLK_TCK")
            others = max(0.0, ((b1 - b0) / hz - (_self_cpu() - me0)) / (w1 - w0))
            block = []
            for r in impls:
                g = got[r.name]
                row = dict(envs=n, irs_bits=bits, impl=r.name,
                           step=statistics.median(x["step"] for x in g),
                           full=statistics.median(x["full"] for x in g),
                           step_all=[x["step"] for x in g], full_all=[x["full"] for x in g],
                           cores=statistics.median(x["cores"] for x in g),
                           others_busy_cores=others)
                if isinstance(r, CliRow):
                    row["option_mix"] = g[-1]["mix"]
                    row["backend"] = g[-1]["backend"]
                    row["steps_per_rep"] = r.steps
                elif isinstance(r, JaxRow):
                    row["compile_s"] = r.compile_s
                    row["steps_per_rep"] = r.calls * r.CHUNK
                else:
                    row["steps_per_rep"] = r.k
                    if hasattr(r, "backend"):
                        row["backend"] = r.backend
                block.append(row)
            cli = block[0]
            for row in block:
                row["cli_over_row_step"] = cli["step"] / row["step"]
                row["cli_over_row_full"] = cli["full"] / row["full"]
            rows += block
            print(f"# done N={n} bits={bits} ({time.perf_counter() - t_all:.0f} s)", flush=True)
            del impls
    meta["loadavg_end"] = os.getloadavg()
    meta["wall_s"] = time.perf_counter() - t_all
    return meta, rows


def table(meta, rows) -> str:
    out = [f"CPU: {meta['cpu']} ({meta['nproc']} cores); load average {meta['loadavg_start'][0]:.1f}"
           f" at the start, {meta['loadavg_end'][0]:.1f} at the end; median of {meta['reps']}"
           f" repetitions of ~{meta['seconds_per_rep']} s.",
           "",
           "| N | IRS | implementation | step [env-steps/s] | random + step [env-steps/s] |"
           " airis CLI ÷ row, step | airis CLI ÷ row, random + step | cores | others |",
           "|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        irs = "closed form" if r["irs_bits"] == 0 else f"{r['irs_bits']}-bit"
        out.append(f"| {r['envs']} | {irs} | {r['impl']} | {r['step']:.3e} | {r['full']:.3e} |"
                   f" {r['cli_over_row_step']:.2f}× | {r['cli_over_row_full']:.2f}× |"
                   f" {r['cores']:.2f} | {r['others_busy_cores']:.2f} |")
    out.append("")
    for r in rows:
        if r["impl"].startswith("airis VecEnv"):
            irs = "closed form" if r["irs_bits"] == 0 else f"{r['irs_bits']}-bit"
            out.append(f"- VecEnv from Python at N = {r['envs']}, {irs}: "
                       f"{100 / r['cli_over_row_step']:.0f} % of the Rust batch (step), "
                       f"{100 / r['cli_over_row_full']:.0f} % (random + step).")
    th = meta["threads"]
    out.append(f"- Threads: airis CLI --threads {th['airis_cli']}, VecEnv RAYON_NUM_THREADS="
               f"{th['vecenv']}, NumPy {th['numpy']}, JAX {th['jax']}"
               + (f" (jax {meta['jax']})" if "jax" in meta else "") + f"; NumPy {meta['numpy']}.")
    return "\n".join(out)


def main():
    a = ARGS
    a.kernels = [k for k in a.kernels.split(",") if k]
    meta, rows = run(a)
    text = table(meta, rows)
    print(text)
    if a.json:  # atomically: a reader never sees half a file
        tmp = a.json.with_name(a.json.name + ".tmp")
        tmp.write_text(json.dumps(dict(meta=meta, rows=rows, markdown=text), indent=1))
        os.replace(tmp, a.json)


if __name__ == "__main__":
    main()
