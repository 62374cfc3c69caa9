"""Shares of a perf profile by category (gemm kernels, element-wise passes, kernel, memset, ...):
python perf_split.py PERF_DATA...; prints a Markdown table."""
import subprocess, sys, re, collections
def split(path):
    out = subprocess.run(["perf","report","-i",path,"--no-children","-g","none","--sort","dso,sym","--stdio"],capture_output=True,text=True).stdout
    cats = collections.Counter()
    for line in out.splitlines():
        m = re.match(r"\s+([\d.]+)%\s+(\S+)\s+\[(.)\]\s+(.*)", line)
        if not m: continue
        pct, dso, kind, sym = float(m.group(1)), m.group(2), m.group(3), m.group(4)
        if kind == 'k': c = 'kernel (page faults, scheduling, IPIs)'
        elif 'microkernel' in sym: c = 'gemm microkernels'
        elif 'gemm' in sym: c = 'gemm packing and driver'
        elif 'memset' in sym: c = 'memset'
        elif 'memmove' in sym or 'memcpy' in sym: c = 'memmove'
        elif 'rayon' in sym or 'FnMut' in sym or 'call_mut' in sym or 'learn::linear' in sym or 'learn::dense' in sym or 'sched_yield' in sym: c = 'element-wise passes and pool'
        elif 'Adam' in sym or 'axpy' in sym: c = 'Adam and soft updates'
        elif 'malloc' in sym or 'free' in sym or 'calloc' in sym: c = 'malloc/free'
        else: c = 'other'
        cats[c] += pct
    return cats
paths = sys.argv[1:]
res = [split(p) for p in paths]
keys = sorted(set(k for r in res for k in r), key=lambda k: -res[0].get(k,0))
print("| share of samples | " + " | ".join(p.split('/')[-1].replace('.data','') for p in paths) + " |")
print("|---|" + "---:|"*len(paths))
for k in keys:
    print(f"| {k} | " + " | ".join(f"{r.get(k,0):.1f} %" for r in res) + " |")
