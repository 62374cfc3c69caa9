"""Operations per env-step of the CPU step, counted, and the share of this machine's peak it reaches.

    python bench/opcount.py [--airis target/release/airis] [--envs 65536] [--irs-bits 0]
                            [--json OUT]

How (no hardware counters are needed; this project's VMs have none):
1. Count. `valgrind --tool=callgrind --dump-instr=yes` runs `airis bench --threads 1 --kernel avx2`
   twice, with S and 3S timed steps; the difference of the two runs is exactly 2S steps of the
   random policy and the step (start-up, warm-up and the final report cancel). callgrind gives
   how many times each machine instruction ran; `objdump -d` names it. Each instruction is
   classed (float arithmetic, compare/select, conversion, gather, integer vector, load/store,
   scalar other) and weighted by its lanes (`ymm` 8 float32, `xmm` packed 4, `ss` 1), per
   function group: the step kernel (`env::` and the physics it inlines) and the random policy
   (`policy::`). valgrind does not run AVX-512 code, so the count is of the AVX2 kernel; the
   AVX-512 kernel evaluates the same expressions (the same float operations), in wider vectors.
2. Peak. `bench/fp_peak.c` measures independent float32 multiplies and adds (not fused, as the
   kernel's are) per second at 128/256/512 bits on 1 and 2 threads.
3. Speed. `airis bench` natively, 2 threads, each kernel this CPU has, at the same N.
The share of peak is (float lane-ops per env-step × env-steps/s) ÷ the peak at the kernel's own
vector width (and ÷ the widest one).
Divisions and square roots count as one operation although they occupy the divider for several
cycles; the table lists them apart.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

FP_ARITH = re.compile(r"^v?(add|sub|mul|div|sqrt|min|max|round|rndscale|hadd|fmadd\w*|fmsub\w*|"
                      r"fnmadd\w*|fnmsub\w*)(ps|ss|pd|sd)$")
FP_CMP = re.compile(r"^v?(cmp\w*(ps|ss|pd|sd)|blendv?(ps|pd)|ucomiss|comiss|ucomisd)$")
FP_CVT = re.compile(r"^v?cvt\w+$")
GATHER = re.compile(r"^v(p?gather\w+)$")
LOGIC = re.compile(r"^v?(andn?|x?or)(ps|pd)$")


def lanes(mnemonic: str, operands: str) -> int:
    """float32 (or float64) lanes one instruction works on."""
    if re.search(r"(s[sd](2\w+)?|2s[sd])$", mnemonic) and not re.search(r"p[sd]", mnemonic):
        return 1
    width = 512 if "%zmm" in operands else 256 if "%ymm" in operands else 128
    elem = 64 if mnemonic.endswith("pd") else 32
    return width // elem


def classify(mnemonic: str) -> str:
    m = mnemonic
    if arith := FP_ARITH.match(m):
        return "fp_divsqrt" if arith.group(1) in ("div", "sqrt") else "fp_arith"
    if GATHER.match(m):
        return "gather"
    if FP_CMP.match(m) or LOGIC.match(m):
        return "fp_cmp_select_logic"
    if FP_CVT.match(m):
        return "convert"
    if m.startswith("vp") or m.startswith("p") and m not in ("push", "pop", "pause"):
        return "int_vector"
    if m.startswith(("vmov", "mov", "vbroadcast", "vperm", "vinsert", "vextract", "vshuf",
                     "vunpck", "lea", "push", "pop")):
        return "move_shuffle"
    return "scalar_other"


def callgrind_counts(cmd: list[str]) -> dict[tuple[str, str], dict[int, int]]:
    """{(object, function): {address: times executed}} of one run."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", "--dump-instr=yes",
                        "--compress-strings=no", "--compress-pos=no",
                        f"--callgrind-out-file={out}", *cmd],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        counts: dict = collections.defaultdict(lambda: collections.defaultdict(int))
        ob = fn = ""
        skip = False
        for line in out.read_text().splitlines():
            if skip:  # the line after calls= is the call's inclusive cost, not an instruction
                skip = False
                continue
            if line.startswith("ob="):
                ob = line[3:]
            elif line.startswith("fn="):
                fn = line[3:]
            elif line.startswith("calls="):
                skip = True
            elif line.startswith("0x"):
                addr, _line, cost = line.split()[:3]
                counts[(ob, fn)][int(addr, 16)] += int(cost)
        return counts


def disassemble(binary: str) -> dict[int, tuple[str, str]]:
    """{address: (mnemonic, operands)} of the binary's text."""
    res = {}
    text = subprocess.run(["objdump", "-d", "--no-show-raw-insn", binary], check=True,
                          capture_output=True, text=True).stdout
    for line in text.splitlines():
        m = re.match(r"^\s*([0-9a-f]+):\s+(\S+)\s*(.*)$", line)
        if m:
            res[int(m.group(1), 16)] = (m.group(2), m.group(3))
    return res


def group(fn: str) -> str:
    if "policy" in fn:
        return "random policy (act)"
    if "env::" in fn or "physics" in fn or "fastmath" in fn:
        return "step kernel"
    return "other"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--airis", default=str(REPO / "target" / "release" / "airis"))
    ap.add_argument("--envs", type=int, default=65536)
    ap.add_argument("--irs-bits", type=int, default=0)
    ap.add_argument("--steps", type=int, default=10, help="S: the runs time S and 3S steps")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()

    base = [a.airis, "bench", "--backend", "cpu", "--threads", "1", "--kernel", "avx2",
            "--envs", str(a.envs), "--irs-bits", str(a.irs_bits)]
    runs = [callgrind_counts(base + ["--steps", str(s)]) for s in (a.steps, 3 * a.steps)]
    env_steps = 2 * a.steps * a.envs
    dis = disassemble(a.airis)
    # per group: class -> [instructions, lane-ops]
    table: dict = collections.defaultdict(lambda: collections.defaultdict(lambda: [0.0, 0.0]))
    for key in set(runs[0]) | set(runs[1]):
        ob, fn = key
        g = group(fn)
        for addr in set(runs[0].get(key, {})) | set(runs[1].get(key, {})):
            n = runs[1].get(key, {}).get(addr, 0) - runs[0].get(key, {}).get(addr, 0)
            if n == 0:
                continue
            if not ob.endswith("airis") or addr not in dis:
                table[g]["outside airis (libc, kernel)"][0] += n
                continue
            mn, ops = dis[addr]
            c = classify(mn)
            w = lanes(mn, ops) if c.startswith(("fp", "gather", "convert")) else 1
            if "fmadd" in mn or "fmsub" in mn or "fnmadd" in mn or "fnmsub" in mn:
                w *= 2
            table[g][c][0] += n
            table[g][c][1] += n * w
    per = {g: {c: {"instructions": v[0] / env_steps, "lane_ops": v[1] / env_steps}
               for c, v in sorted(cs.items())} for g, cs in table.items()}

    # the machine's peak and the step's speed
    peak_bin = Path(tempfile.gettempdir()) / "airis_fp_peak"
    subprocess.run(["gcc", "-O2", "-march=native", "-ffp-contract=off", "-pthread",
                    str(REPO / "bench" / "fp_peak.c"), "-o", str(peak_bin)], check=True)
    peak = {t: json.loads(subprocess.run([str(peak_bin), str(t)], check=True,
                                         capture_output=True, text=True).stdout)
            for t in (1, 2)}
    speed = {}
    for k in ("avx512", "avx2", "portable"):
        r = subprocess.run([a.airis, "bench", "--backend", "cpu", "--threads", "2",
                            "--kernel", k, "--envs", str(a.envs), "--irs-bits",
                            str(a.irs_bits), "--json"], capture_output=True, text=True)
        if r.returncode == 0:
            speed[k] = json.loads(r.stdout)["step_env_steps_per_s"]

    cpu = next((l.split(":", 1)[1].strip() for l in
                subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
                if l.startswith("Model name")), platform.processor())
    step = per.get("step kernel", {})
    fp = sum(v["lane_ops"] for c, v in step.items() if c in ("fp_arith", "fp_divsqrt"))
    instr = sum(v["instructions"] for v in step.values())
    widest = max(peak[2]["lane_ops_per_s"].items(), key=lambda kv: int(kv[0]))
    print(f"CPU: {cpu}; N = {a.envs}, IRS bits {a.irs_bits}; counted over {env_steps} env-steps "
          f"of the AVX2 kernel (callgrind)\n")
    for g, cs in per.items():
        tot = sum(v["instructions"] for v in cs.values())
        print(f"{g}: {tot:.1f} instructions per env-step")
        for c, v in cs.items():
            print(f"    {c:32s} {v['instructions']:8.2f} instr  {v['lane_ops']:8.2f} lane-ops")
    print(f"\nstep kernel: {fp:.1f} float lane-ops per env-step, {instr:.1f} instructions")
    for t in (1, 2):
        print(f"peak, {t} thread(s): " + ", ".join(
            f"{w}-bit {v:.3e}" for w, v in peak[t]["lane_ops_per_s"].items()) + " lane-ops/s")
    shares = {}
    width = {"avx512": "512", "avx2": "256", "portable": "128"}
    for k, v in speed.items():
        w = width[k] if width[k] in peak[2]["lane_ops_per_s"] else widest[0]
        shares[k] = {"of_own_width": fp * v / peak[2]["lane_ops_per_s"][w],
                     "of_widest": fp * v / widest[1]}
        print(f"{k:8s} step {v:.3e} env-steps/s (2 threads) -> {fp * v:.3e} float lane-ops/s = "
              f"{100 * shares[k]['of_own_width']:.1f} % of the {w}-bit 2-thread peak, "
              f"{100 * shares[k]['of_widest']:.1f} % of the {widest[0]}-bit one")
    if a.json:
        tmp = a.json.with_name(a.json.name + ".tmp")
        tmp.write_text(json.dumps({"cpu": cpu, "envs": a.envs, "irs_bits": a.irs_bits,
                                      "counted_env_steps": env_steps, "per_env_step": per,
                                      "float_lane_ops_per_env_step": fp, "peak": peak,
                                      "step_env_steps_per_s": speed,
                                      "share_of_peak": shares}, indent=1) + "\n")
        os.replace(tmp, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
