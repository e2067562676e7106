"""What the command line prints for a newcomer to read: the hand configuration of
``bench-detectors`` as lines, SB3's progress, a missing model file's way out."""

import json
import math
import re
import subprocess
import sys


def run(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "osteodrill", *args], capture_output=True, text=True, timeout=600, **kwargs)


def test_bench_detectors_prints_the_hand_as_name_value_unit_lines(tmp_path, server):
    r = run("bench-detectors", "--episodes", "10", "--detectors", "none", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-2000:]
    hand = json.loads((tmp_path / "detectors.json").read_text())["plunge"]["hand"]
    lines = [line.strip() for line in r.stdout.splitlines() if line.strip().startswith("hand.")]
    assert len(lines) == len(hand), r.stdout
    assert "{'" not in r.stdout and not re.search(r"\d\.\d{6,}", r.stdout)  # no raw dict, no 16-digit floats
    for line in lines:
        key, value = line.removeprefix("hand.").split(" = ")
        shown, want = re.findall(r"-?\d[\d.e+-]*", value), hand[key.strip()]
        want = want if isinstance(want, list) else [want]
        if all(isinstance(w, (int, float)) for w in want):
            assert len(shown) == len(want) and all(math.isclose(float(s), w, rel_tol=5e-4) for s, w in zip(shown, want)), line
    values = {k.strip(): v for k, v in (line.removeprefix("hand.").split(" = ") for line in lines)}
    assert values["force_n"].endswith("] N") and values["arm_damping_n_s_per_m"].endswith("] N·s/m"), values
