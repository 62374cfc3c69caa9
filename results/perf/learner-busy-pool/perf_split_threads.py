"""Shares of a perf profile by thread and category: python perf_split_threads.py PERF_DATA...

Unlike ../learner-8192/perf_split.py (all threads together), this splits the samples by thread,
because with learn::busy_pool the pool's other thread is sampled while it polls for work
(sched_yield, __schedule), time it used to spend asleep and unsampled. The driving thread is the one
that polls least; threads with under 5 % of the samples (the main thread that only starts the
pool) are left out. Prints a Markdown table."""
import collections
import re
import subprocess
import sys


def category(sym, kernel):
    if "microkernel" in sym:
        return "gemm microkernels"
    if "gemm" in sym:
        return "gemm packing and driver"
    if "sched_yield" in sym or "__schedule" in sym or "find_work" in sym or "crossbeam" in sym or "yield_now" in sym:
        return "polling for work / scheduling"
    if kernel:
        return "kernel (page faults, syscalls, IPIs)"
    if "memset" in sym:
        return "memset"
    if "memmove" in sym or "memcpy" in sym:
        return "memmove"
    if "Adam" in sym or "adam" in sym or "axpy" in sym:
        return "Adam and soft updates"
    return "element-wise passes, dfdx ops, other"


def split(path):
    out = subprocess.run(["perf", "script", "-i", path, "-F", "tid,ip,sym", "-G"],
                         capture_output=True, text=True).stdout
    per = collections.defaultdict(collections.Counter)
    for line in out.splitlines():
        m = re.match(r"\s*(\d+)\s+([0-9a-f]+)\s+(.*)", line)
        if not m:
            continue
        tid, ip, sym = m.group(1), m.group(2), m.group(3)
        per[tid][category(sym, ip.startswith("ffff"))] += 1
    total = sum(sum(c.values()) for c in per.values())
    # The driving thread first: the one that polls least (the others poll while it works alone).
    poll = "polling for work / scheduling"
    return [c for c in sorted(per.values(), key=lambda c: c.get(poll, 0) / sum(c.values()))
            if sum(c.values()) >= 0.05 * total]


cols, names = [], []
for p in sys.argv[1:]:
    for i, c in enumerate(split(p)):
        cols.append(c)
        names.append(p.split("/")[-1].replace(".data", "") + (" driving" if i == 0 else f" pool {i}"))
keys = sorted({k for c in cols for k in c}, key=lambda k: -sum(c.get(k, 0) / sum(c.values()) for c in cols))
print("| share of the thread's samples | " + " | ".join(names) + " |")
print("|---|" + "---:|" * len(cols))
for k in keys:
    print(f"| {k} | " + " | ".join(f"{100 * c.get(k, 0) / sum(c.values()):.1f} %" for c in cols) + " |")
print("| samples | " + " | ".join(str(sum(c.values())) for c in cols) + " |")
