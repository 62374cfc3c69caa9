"""What the driving thread runs while the pool's other thread finds no work:
python serial_stretches.py PERF_DATA [FRAMES]

With learn::busy_pool the pool's other thread is sampled all along: while it has a job its samples
are in gemm or the passes, while it has none they are in its polls (sched_yield, rayon's search
for work). perf samples both threads at the same rate, so the driving thread's samples taken
while the other thread's nearest sample is a poll are the update's serial stretches. This
attributes them to the driving thread's innermost `airis::learn` frames (recorded with
`--call-graph fp` from a build with frame pointers). Prints Markdown."""
import bisect
import collections
import re
import subprocess
import sys


def polling(sym):
    return any(s in sym for s in ("sched_yield", "__schedule", "find_work", "crossbeam",
                                  "yield_now", "busy_pool", "wait_until", "steal"))


def samples(path):
    """[(tid, time, [frames innermost first])]."""
    out = subprocess.run(["perf", "script", "-i", path, "-F", "tid,time,ip,sym"],
                         capture_output=True, text=True).stdout
    res, cur = [], None
    for line in out.splitlines():
        head = re.match(r"\s*(\d+)\s+(\d+\.\d+):\s*$", line)
        if head:
            cur = (int(head.group(1)), float(head.group(2)), [])
            res.append(cur)
            continue
        frame = re.match(r"\s+([0-9a-f]+)\s+(.*)", line)
        if frame and cur is not None:
            cur[2].append(frame.group(2))
    return res


def learner_frame(frames, depth):
    """The innermost `depth` frames that are the learner's own code, outside the pool's plumbing."""
    own = []
    for f in frames:
        f = re.sub(r"::h[0-9a-f]{16}", "", f).split("+0x")[0]
        if "airis::learn" in f and "busy_pool" not in f and "closure" not in f:
            own.append(f.replace("airis::learn::", ""))
        if len(own) == depth:
            break
    return " < ".join(own) if own else "(outside airis::learn: " + (frames[0][:60] if frames else "?") + ")"


def main():
    path = sys.argv[1]
    depth = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    s = samples(path)
    by_tid = collections.defaultdict(list)
    for tid, t, fr in s:
        by_tid[tid].append((t, fr))
    tids = sorted(by_tid, key=lambda k: -len(by_tid[k]))[:2]
    poll_share = {k: sum(polling(" ".join(fr[:3])) for _, fr in by_tid[k]) / len(by_tid[k]) for k in tids}
    drive, pool = sorted(tids, key=lambda k: poll_share[k])
    pt = [t for t, _ in by_tid[pool]]
    pp = [polling(" ".join(fr[:3])) for _, fr in by_tid[pool]]
    serial = collections.Counter()
    both = 0
    for t, fr in by_tid[drive]:
        if polling(" ".join(fr[:3])):
            continue
        i = bisect.bisect_left(pt, t)
        near = min((j for j in (i - 1, i) if 0 <= j < len(pt)), key=lambda j: abs(pt[j] - t))
        if pp[near]:
            serial[learner_frame(fr, depth)] += 1
        else:
            both += 1
    n = len(by_tid[drive])
    tot = sum(serial.values())
    print(f"driving thread {drive}: {n} samples; working while the other thread works: {both} "
          f"({100 * both / n:.1f} %); working while it polls: {tot} ({100 * tot / n:.1f} %); "
          f"the other thread polls in {100 * poll_share[pool]:.1f} % of its {len(pt)} samples\n")
    print("| driving thread's frames while the other polls | samples | of the driving thread |")
    print("|---|---:|---:|")
    for k, c in serial.most_common(25):
        print(f"| `{k}` | {c} | {100 * c / n:.1f} % |")


main()
