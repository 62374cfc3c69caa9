"""Tables of this folder's JSONs (side_by_side-*.json, parts-*.json): python table.py"""
import json, glob
from pathlib import Path
H = Path(__file__).parent
print("| run | load avg (start) | others [cores] | CLI CF [µs/step] | CF like for like | CF defaults | CLI 2-bit [µs/step] | 2-bit like for like | 2-bit defaults |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
for r in range(1, 6):
    for w in ("before", "after"):
        f = H / f"side_by_side-{w}-{r}.json"
        if not f.exists():
            continue
        d = json.load(open(f))
        rows = {(x["irs_bits"], x["impl"]): x for x in d["rows"]}
        cells = []
        for b in (0, 2):
            cli = rows[(b, "airis CLI (Rust batch)")]
            l = rows[(b, "airis VecEnv (Python)")]
            df = rows[(b, "airis VecEnv (Python), defaults (NEXT_STEP, copies)")]
            us = lambda x: 65536 / x["step"] * 1e6
            cells += [f"{us(cli):.0f}", f"{l['step']/cli['step']:.0%} ({us(l):.0f} µs)",
                      f"{df['step']/cli['step']:.0%} ({us(df):.0f} µs)"]
        oth = max(x.get("others_busy_cores", 0) for x in d["rows"])
        print(f"| {w} {r} | {d['meta']['loadavg_start'][0]:.1f} | {oth:.2f} | " + " | ".join(cells).replace("%", " %") + " |")
print()
for case in ("0-like for like", "0-defaults", "2-like for like", "2-defaults"):
    P = {w: [json.load(open(f))["parts"][case] for f in sorted(glob.glob(str(H / f"parts-{w}-*.json")))] for w in ("before", "after")}
    print(f"{case}: | part | before (runs 1-4, loaded) | after (1-4, loaded) | before (5-6, idle) | after (5-6, idle) |")
    for k in P["before"][0]:
        if all(p[k] < 0.5 for w in P for p in P[w]):
            continue
        c = []
        for sl in (slice(0, 4), slice(4, 6)):
            for w in ("before", "after"):
                v = [p[k] for p in P[w][sl]]
                c.append(f"{min(v):.0f}–{max(v):.0f}")
        print(f"| {k} | " + " | ".join([c[0], c[1], c[2], c[3]]) + " |")
    print()
