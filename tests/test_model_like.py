"""The loop measured with model-like answers: the ``mimic`` backend and ``mrta bench inference``."""

from __future__ import annotations

import json

from mrta.core import registry
from mrta.core.inference import GenerationRequest, extract_formula
from mrta.core.issue import describe
from mrta.core.verify import verify
from mrta.plugins.backends.mimic import RIGHT, WRONG, MimicBackend
from mrta.runtime.bench import inference as inference_bench


def _answers(world, region, seeds=range(40)):
    state = world.initial_state()
    issue = describe(world, state, region)
    out = []
    for seed in seeds:
        backend = MimicBackend(seed=seed)
        raw = backend.generate(GenerationRequest(world, state, issue, prompt=""))
        out.append((backend.last_style, extract_formula(raw)))
    return state, issue, out


def test_mimic_is_registered_seeded_and_writes_many_styles():
    assert "mimic" in registry.registry("backend")
    world = inference_bench.example("greenhouse")
    _, _, first = _answers(world, "bed")
    _, _, again = _answers(world, "bed")
    assert first == again  # same seed, same answer
    styles = {style for style, _ in first}
    assert styles & set(RIGHT) and styles & set(WRONG) and len(styles) >= 5
    assert any("<>" in f for _, f in first) and any("|" in f for _, f in first)


def test_the_oracle_agrees_with_the_styles_and_the_verifier_at_rule_sites():
    for site, region in (("greenhouse", "bed"), ("greenhouse", "bench"), ("warehouse", "p2"), ("chemlab", "p1")):
        world = inference_bench.example(site)
        state, issue, answers = _answers(world, region)
        for style, formula in answers:
            right = inference_bench.repairs_every_run(world, state, issue, formula)
            if style in RIGHT:
                assert right, (site, style, formula)
            assert verify(world, state, issue, formula).ok is right, (site, style, formula)


def test_model_like_bench_reports_every_site():
    report = inference_bench.model_like(repeat=2, seed=1)
    assert set(report["sites"]) == {"chemlab", "warehouse", "greenhouse"}
    for site, row in report["sites"].items():
        assert row["tasks"] == {"chemlab": 10, "warehouse": 6, "greenhouse": 6}[site]
        assert row["right_accepted"] == row["right"] > 0, site  # no right formula rejected
        assert row["wrong_caught"] == row["wrong"], site  # no wrong formula let through
        assert row["plans_ok"] == row["tasks"] - row["fail_safes"], site
    assert sum(r["wrong"] for r in report["sites"].values()) > 0


def test_cli_bench_inference_prints_the_model_like_table(cli):
    r = cli("bench", "inference", "--repeat", "1", "--json")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert set(doc["model_like"]["sites"]) == {"chemlab", "warehouse", "greenhouse"}
    text = cli("bench", "inference", "--repeat", "1")
    assert "model-like answers" in text.out and "greenhouse" in text.out
