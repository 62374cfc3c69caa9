"""airis's learner against the PyTorch peer, side by side in one run.

For each batch size it alternates `airis bench-learn --algo ct-maddpg` and the PyTorch update of
the same networks (learn_torch.py) `--rounds` times and reports the medians, the speed-up
(PyTorch ms / airis ms; > 1 means airis is faster), and each side's matmul GFLOP/s from the same
FLOP count (src/learn/update_bench.rs), next to a large square GEMM (2048³) at the same thread
count in each side's matmul library, PyTorch's and airis's (gemm 0.19, `airis bench-learn
--gemm-peak`). The faster of the two is the machine's practical matmul peak that the percentages
are of: one library can reach far more than the other on a CPU it was not tuned for.

    python bench/peers/learn_side_by_side.py [--airis target/release/airis] [--threads 2] [--json OUT]
"""

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from learn_torch import time_updates  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]


def cpu_model():
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((l.split(":", 1)[1].strip() for l in out.splitlines() if l.startswith("Model name:")), "unknown")


def gemm_peak(threads, n=2048, reps=10):
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(2):
        a @ b
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def airis_update(bin, h, b, threads, repeats):
    r = subprocess.run([bin, "bench-learn", "--algo", "ct-maddpg", "--hidden", str(h), "--batch", str(b),
                        "--threads", str(threads), "--repeats", str(repeats), "--json"],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def airis_gemm_peak(bin, threads):
    r = subprocess.run([bin, "bench-learn", "--gemm-peak", "--threads", str(threads), "--json"],
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])["gemm_peak"]["gflops"]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--airis", default=str(ROOT / "target" / "release" / "airis"))
    p.add_argument("--peak-airis", help="the binary that times airis's 2048³ product (default --airis; "
                   "one of a commit before `bench-learn --gemm-peak` needs a newer one)")
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch", type=int, nargs="+", default=[128, 1024, 4096])
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3, help="timed blocks per side per round")
    p.add_argument("--json")
    a = p.parse_args()

    torch_peak = gemm_peak(a.threads)
    airis_peak = airis_gemm_peak(a.peak_airis or a.airis, a.threads)
    peak = max(torch_peak, airis_peak)
    rows, kernels = [], "unknown"
    for b in a.batch:
        ours, theirs, flops = [], [], None
        for _ in range(a.rounds):
            r = airis_update(a.airis, a.hidden, b, a.threads, a.repeats)
            ours.append(r["ms_per_update"])
            kernels = r.get("kernels", kernels)  # (a binary older than the field has none)
            flops = r["matmul_flops"]
            theirs.append(time_updates(a.hidden, b, a.threads, a.repeats)["ms_per_update"])
        ms_a, ms_t = statistics.median(ours), statistics.median(theirs)
        rows.append({"batch": b, "hidden": a.hidden, "threads": a.threads, "airis_ms": ms_a, "pytorch_ms": ms_t,
                     "speedup": ms_t / ms_a, "matmul_flops": flops,
                     "airis_gflops": flops / ms_a / 1e6, "pytorch_gflops": flops / ms_t / 1e6})
    cpu = cpu_model()
    # The instruction sets each side's products ran in (ATEN_CPU_CAPABILITY and
    # MKL_ENABLE_INSTRUCTIONS hold PyTorch to AVX2, `cargo build --no-default-features` airis).
    torch_isa = torch.backends.cpu.get_cpu_capability()
    mkl_isa = os.environ.get("MKL_ENABLE_INSTRUCTIONS")
    print(f"CPU: {cpu}; {a.threads} threads; kernels: airis {kernels}, PyTorch {torch_isa}"
          + (f" (MKL_ENABLE_INSTRUCTIONS={mkl_isa})" if mkl_isa else ""))
    print(f"PyTorch {torch.__version__}; large GEMM (2048³) "
          f"{torch_peak:.1f} GFLOP/s in PyTorch, {airis_peak:.1f} in airis's gemm 0.19 (percentages "
          f"of the faster); median of {a.rounds} alternating rounds\n")
    print("| B | airis ms/update | PyTorch ms/update | airis speed-up | airis GFLOP/s | PyTorch GFLOP/s |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['batch']} | {r['airis_ms']:.2f} | {r['pytorch_ms']:.2f} | {r['speedup']:.2f}× | "
              f"{r['airis_gflops']:.1f} ({r['airis_gflops'] / peak:.0%}) | {r['pytorch_gflops']:.1f} ({r['pytorch_gflops'] / peak:.0%}) |")
    if a.json:
        path = pathlib.Path(a.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        out = {"cpu": cpu, "threads": a.threads, "torch": torch.__version__, "airis_kernels": kernels,
               "torch_cpu_capability": torch_isa, "mkl_enable_instructions": mkl_isa,
               "gemm_peak_gflops": torch_peak,
               "airis_gemm_peak_gflops": airis_peak, "rows": rows}
        with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
            json.dump(out, f, indent=1)
        os.replace(f.name, path)


if __name__ == "__main__":
    main()
