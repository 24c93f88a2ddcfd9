"""``docs/keys.md`` is generated from ``swarmcast.core.keys`` (its constants, their shape and unit
comments, its sections) and cannot go stale: every constant appears in it, and the file equals what
the generator writes. Regenerate with ``python tests/unit/test_keys_doc.py``."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "keys.md"
KEYS = REPO / "framework" / "core" / "keys.py"
LINE = re.compile(r"^(?P<name>[A-Z_0-9]+): NestedKey = (?P<key>\([^)]*\))\s*#\s*(?P<shape>\[[^\]]*\])?\s*(?P<rest>.*)$")
SECTION = re.compile(r"^# --- (?P<title>.+?) -+$")
UNITS = ("m/s^2", "m/s", "m", "bool", "int64", "float64", "float {0,1}")
#: Who writes the keys of each section of the module, and the keys written by someone else.
WRITERS = {
    "scenario (static per episode)": "the scenario sampler (`swarmcast.sim.scenario.sample_scenarios`), "
                                     "carried by the env",
    "per-drone state (env observation)": "the env (`swarmcast.sim.env.SwarmEnv`)",
    "communication (channel transforms)": "the channel (a `MessageChannel`)",
    "predictions (predictor plugins)": "the predictor",
    "controller diagnostics": "the controller (`DMPC`)",
    "dataset-only keys": "`swarmcast.sim.rollout.to_episodes` (datasets)",
    "per-sample predictor features (docs/predictors.md §1)": "the feature builder (`swarmcast.data.features`)",
}
WRITTEN_BY = {
    "AGENT_POS_MEASURED": "the sensing model (`MeasurementNoise`)",
    "AGENT_POS_OBSERVED": "the sensing model, when it models each observer's view",
    **dict.fromkeys(("AGENT_PLAN", "AGENT_NEXT_REFERENCE", "AGENT_CONTROL_POINTS", "AGENT_QP_STATUS",
                     "AGENT_FAIL_STREAK"), "the controller (the env carries them to the next step)"),
    "AGENT_NEIGHBOURS": "the channel (a `MessageChannel`)",
    "AGENT_GOAL_OFFSET": "the scenario sampler, with `goal_spread > 0` only (carried by the env)",
    "MSG_Z": "a message codec's `encode` (in closed loop, on the sender's behalf)",
}


def rows() -> list[tuple[str, str, str, str, str, str, str]]:
    """``(section, key tuple, constant, shape, unit, meaning, writer)`` of every key constant."""
    section, out = "", []
    for line in KEYS.read_text(encoding="utf-8").splitlines():
        if (head := SECTION.match(line)) is not None:
            section = head["title"]
        elif (found := LINE.match(line)) is not None:
            rest = found["rest"].strip()
            unit = next((u for u in UNITS if rest == u or rest.startswith(u + ",") or rest.startswith(u + " ")), "")
            meaning = rest[len(unit):].lstrip(", ").strip()
            writer = WRITTEN_BY.get(found["name"], WRITERS.get(section, ""))
            key = repr(ast.literal_eval(found["key"]))
            out.append((section, key, found["name"], found["shape"] or "", unit, meaning, writer))
    return out


def render() -> str:
    lines = ["# TensorDict keys", "",
             "Every nested key swarmcast reads or writes, by its constant in `swarmcast.core.keys` (import the",
             "constant, never spell the tuple). Generated from that module by `python tests/unit/test_keys_doc.py`",
             "(a test fails when the two differ). Shapes: `S` scenarios (the env batch), `N` padded drones",
             "(`(\"agents\",\"mask\")` says which are real), `K` neighbour slots (4), `P` plan samples (16), `M`",
             "obstacles (2), `C` control-point numbers (54), `H` history steps, `L` latent numbers, `[*B]` any",
             "per-sample batch. Rollouts and datasets put time after the scenario dimension (`[S, T, N, ...]`).",
             "Metres and the world frame unless stated; float32 outside the QP, float64 inside it.", ""]
    section = None
    for sec, key, name, shape, unit, meaning, writer in rows():
        if sec != section:
            section = sec
            lines += ["", f"## {sec[0].upper()}{sec[1:]}", "",
                      "| key | constant | shape | unit / type | meaning | written by |", "|---|---|---|---|---|---|"]
        lines.append(f"| `{key}` | `{name}` | `{shape}` | {unit or '–'} | {meaning.replace('|', '/')} | {writer} |")
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


def test_every_key_constant_is_in_docs_keys_md():
    from swarmcast.core import keys

    constants = [n for n, v in vars(keys).items() if n.isupper() and isinstance(v, tuple)]
    text = DOC.read_text(encoding="utf-8")
    missing = [n for n in constants if f"`{n}`" not in text or f"`{getattr(keys, n)!r}`" not in text]
    assert not missing, f"docs/keys.md lacks {missing}; regenerate: python tests/unit/test_keys_doc.py"
    assert len(rows()) == len(constants), "a key constant is not of the form NAME: NestedKey = (...)  # [shape] ..."


def test_docs_keys_md_is_what_the_generator_writes():
    assert DOC.read_text(encoding="utf-8") == render(), "stale docs/keys.md: python tests/unit/test_keys_doc.py"


if __name__ == "__main__":
    DOC.write_text(render(), encoding="utf-8")
    print(f"wrote {DOC} ({len(rows())} keys)")
