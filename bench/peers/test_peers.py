"""pytest bench/peers/test_peers.py: the NumPy and JAX ports against airis.VecEnv (check_peers)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
pytest.importorskip("airis")
import check_peers  # noqa: E402

PORTS = ["numpy", pytest.param("jax", marks=pytest.mark.skipif(
    not __import__("importlib").util.find_spec("jax"), reason="jax not installed"))]


@pytest.mark.parametrize("port", PORTS)
@pytest.mark.parametrize("scenario", list(check_peers.SCENARIOS))
def test_port_matches_airis(scenario, port):
    slots = 400 if scenario == "P1" else 200
    r = check_peers.check(scenario, envs=256, slots=slots, ports=(port,))
    assert not check_peers.verdict(r), r
    assert r[port]["episodes_compared"] > 0
