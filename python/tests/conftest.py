import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def airis_bin() -> pathlib.Path:
    """The CLI the Python results are checked against: $AIRIS_BIN, else target/release/airis
    (built by the README's test command before pytest runs). Missing is a failure, not a skip."""
    p = pathlib.Path(os.environ.get("AIRIS_BIN", ROOT / "target" / "release" / "airis"))
    if not p.exists():
        pytest.fail(f"{p} not found: build it with `cargo build --release` or set AIRIS_BIN")
    return p


def run_cli(bin, *args):
    return subprocess.run([str(bin), *map(str, args)], capture_output=True, text=True)
