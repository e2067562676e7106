"""docs/model.md cannot drift from the code: every default in its parameter tables is the
server's own default (the effective configuration of a session made with no configuration),
and every key of the physics tables is documented."""

import math
import pathlib
import re

import tomllib

DOC = pathlib.Path(__file__).resolve().parent.parent / "docs" / "model.md"
PHYSICS = ("timing", "slave", "master", "haptic", "bit", "cutting", "feed", "hand", "finger", "sensors", "thermal", "bone")
# Sensor ranges are quoted in the basis column (their min/max are not rows of their own).
UNDOCUMENTED = re.compile(r"^sensors\.\w+\.(min|max)$")


def documented() -> dict[str, object]:
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| `([a-z0-9_.]+)` \| `([^`]+)` \|", line)
        if m:
            rows[m.group(1)] = tomllib.loads(f"v = {m.group(2)}")["v"]
    return rows


def leaves(table: dict, prefix: str = ""):
    for k, v in table.items():
        if isinstance(v, dict):
            yield from leaves(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def same(a, b) -> bool:
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and not isinstance(a, bool) and isinstance(b, (int, float)) and not isinstance(b, bool):
        return math.isclose(a, b, rel_tol=1e-7, abs_tol=0.0)
    return a == b


def test_every_documented_default_is_the_servers_and_every_key_is_documented(client):
    session = client.create_session("FeedControl", 1)
    defaults = dict(leaves(tomllib.loads(session.config_toml)))
    session.close()
    doc = documented()
    assert len(doc) > 60
    wrong = {k: (v, defaults.get(k, "missing")) for k, v in doc.items() if not same(v, defaults.get(k))}
    assert wrong == {}, f"docs/model.md defaults that are not the code's (doc, code): {wrong}"
    physics = {k for k in defaults if k.split(".")[0] in PHYSICS and not UNDOCUMENTED.match(k)}
    assert sorted(physics - set(doc)) == []
