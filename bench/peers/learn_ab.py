"""Two airis binaries and the PyTorch peer, interleaved: an A/B of a learner change in one window.

For each batch size and round it runs `airis bench-learn --algo ct-maddpg` with the old binary,
then the new one, then the PyTorch update of the same networks (learn_torch.py), so that all three
see the same load; it reports per batch the medians, the median of the rounds' new ÷ old time
ratios, and each binary's speed against PyTorch (PyTorch ms ÷ airis ms; > 1: airis is faster).
On a machine shared with other work, read the ratios, not the milliseconds.

    python bench/peers/learn_ab.py --old OLD_BIN --new NEW_BIN --threads 2 --batch 128 1024 [--json OUT]
"""

import argparse
import json
import os
import pathlib
import statistics
import sys
import tempfile
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from learn_side_by_side import airis_update, cpu_model  # noqa: E402
from learn_torch import time_updates  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", required=True)
    p.add_argument("--new", required=True)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch", type=int, nargs="+", default=[128, 1024, 4096, 8192])
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--repeats", type=int, default=3, help="timed blocks per side per round")
    p.add_argument("--json")
    a = p.parse_args()

    rows = []
    for b in a.batch:
        old, new, torch_ms = [], [], []
        for _ in range(a.rounds):
            old.append(airis_update(a.old, a.hidden, b, a.threads, a.repeats)["ms_per_update"])
            new.append(airis_update(a.new, a.hidden, b, a.threads, a.repeats)["ms_per_update"])
            torch_ms.append(time_updates(a.hidden, b, a.threads, a.repeats)["ms_per_update"])
        m_old, m_new, m_t = statistics.median(old), statistics.median(new), statistics.median(torch_ms)
        rows.append({"batch": b, "hidden": a.hidden, "threads": a.threads, "old_ms": old, "new_ms": new,
                     "pytorch_ms": torch_ms, "new_over_old": statistics.median(n / o for n, o in zip(new, old)),
                     "old_speed_vs_pytorch": m_t / m_old, "new_speed_vs_pytorch": m_t / m_new})
        r = rows[-1]
        print(f"B={b} T={a.threads}: old {m_old:.2f} ms, new {m_new:.2f} ms, PyTorch {m_t:.2f} ms; "
              f"new/old time {r['new_over_old']:.3f}; vs PyTorch old {r['old_speed_vs_pytorch']:.2f}x, "
              f"new {r['new_speed_vs_pytorch']:.2f}x", flush=True)
    if a.json:
        path = pathlib.Path(a.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        out = {"cpu": cpu_model(), "threads": a.threads, "torch": torch.__version__, "old": a.old, "new": a.new,
               "rounds": a.rounds, "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "load_average": os.getloadavg(), "rows": rows}
        with tempfile.NamedTemporaryFile("w", dir=path.parent, delete=False, suffix=".tmp") as f:
            json.dump(out, f, indent=1)
        os.replace(f.name, path)


if __name__ == "__main__":
    main()
