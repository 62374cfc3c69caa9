"""GFLOP/s and share of a GEMM rate per batch from a learn_ab.py JSON file: python gemm_share.py FILE PEAK_GFLOPS.

The FLOP count is update_bench::ct_maddpg_flops (width 256)."""
def flops(b, h=256):
    o, m, a = 12, 3, 2
    actor = lambda out: o*h + h*h + h*out
    critic = (o+m+a)*h + h*h + h
    backward = lambda macs, first: 2.0*macs - first
    first_actor = o*h
    critic_step = actor(m) + actor(a) + 2.0*critic + backward(critic, (o+m+a)*h)
    critic_to_actions = critic - o*h
    actor_step = actor(m) + actor(a) + critic + critic_to_actions + backward(actor(m), first_actor) + backward(actor(a), first_actor)
    return 2.0*b*(critic_step + actor_step)
import json, sys
d = json.load(open(sys.argv[1])); peak = float(sys.argv[2])
import statistics as st
for r in d['rows']:
    f = flops(r['batch'])
    for k in ['old_ms','new_ms','pytorch_ms']:
        ms = st.median(r[k]); g = f/ms/1e6
        print(r['batch'], k, f"{ms:.2f} ms", f"{g:.1f} GFLOP/s", f"{g/peak:.0%}")
