"""``mrta infer`` and ``mrta verify``: exit codes 0/1/2 and the JSON shapes."""

from __future__ import annotations

import json

import pytest

from .conftest import CHEMLAB

S2 = ["--set", "p4.reagent=2", "--set", "p4.water=5", "--threshold", "p4.water=8"]


@pytest.fixture(autouse=True)
def _private_library(tmp_path, monkeypatch):
    monkeypatch.setenv("MRTA_TASK_LIBRARY", str(tmp_path / "tasks.sqlite"))


def verify(cli, formula, *extra):
    return cli("verify", str(CHEMLAB), "--region", "p4", *S2, "--ltl", formula, *extra)


def test_verify_accepts_with_exit_0_and_json_shape(cli):
    r = verify(cli, "F (p7 & F (p2 & F (p4)))", "--json")
    assert r.code == 0
    assert json.loads(r.out) == {"ok": True, "reasons": [], "counterexample": [], "rules": []}


def test_verify_rejects_with_exit_1_and_reasons(cli):
    r = verify(cli, "F (p7 & F p4)", "--json")
    assert r.code == 1
    doc = json.loads(r.out)
    assert set(doc) == {"ok", "reasons", "counterexample", "rules"}
    assert doc["ok"] is False and any("p2" in reason for reason in doc["reasons"])
    assert doc["counterexample"] == ["p7", "p4"]


def test_verify_text_output(cli):
    r = verify(cli, "F (p7 & F p4)")
    assert r.code == 1 and "rejected" in r.out and "p7 → p4" in r.out


def test_unparseable_formula_is_a_rejection(cli):
    r = verify(cli, "F (p7 &", "--json")
    assert r.code == 1 and json.loads(r.out)["reasons"][0].startswith("syntax")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["verify", str(CHEMLAB), "--region", "p9", "--ltl", "F p1"], "known: p0, p1, p2"),
        (["infer", str(CHEMLAB), "--region", "p9"], "known: p0, p1, p2"),
        (["verify", str(CHEMLAB), "--region", "p4", "--set", "p4.gold=1", "--ltl", "F p4"], "unknown resource"),
        (["infer", str(CHEMLAB), "--region", "p4", "--backend", "nope"], "unknown backend"),
        (["infer", str(CHEMLAB), "--region", "p4", "--backend-config", "model"], "KEY=VALUE"),
        (["infer", str(CHEMLAB), "--region", "p4", "--max-regenerations", "-1"], "0 or more"),
    ],
)
def test_bad_input_exits_2(cli, args, message):
    r = cli(*args)
    assert r.code == 2 and message in r.err and "Traceback" not in r.err


@pytest.mark.parametrize("command", ["infer", "verify"])
def test_nothing_to_repair(cli, command):
    extra = ["--ltl", "F p0"] if command == "verify" else []
    r = cli(command, str(CHEMLAB), "--region", "p0", *extra)
    assert r.code == 0 and "nothing to repair" in r.out


def test_infer_json(cli):
    r = cli("infer", str(CHEMLAB), "--region", "p4", *S2, "--json")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["ok"] is True and doc["formula"] == "F(p2 & F p4) & F((p7 | p6) & F p4)"
    assert doc["fail_safe"] is None and doc["regenerations"] == 0
    assert doc["required"] == {"carry_reagent": 3.0, "carry_water": 3.0}
    assert doc["issue"]["region"] == "p4" and doc["attempts"][0]["reasons"] == []
    assert {"generation", "verification", "regeneration"} <= set(doc["timings"])
    assert set(doc["table"]) == {"GT", "VT", "RGT", "NR"}


def test_infer_text_shows_the_trail(cli):
    r = cli("infer", str(CHEMLAB), "--region", "p1", "--no-cache")
    assert r.code == 0
    assert "formula   F(p6 & F p1)" in r.out and "timings" in r.out and "NR 0" in r.out


def test_infer_fail_safe_exits_1(cli, tmp_path):
    answers = tmp_path / "answers.jsonl"
    answers.write_text('"F (p7 & F p4)"\n{"answer": "G p2 & G p4"}\n')
    r = cli(
        "infer",
        str(CHEMLAB),
        "--region",
        "p4",
        *S2,
        "--no-cache",
        "--backend",
        "replay",
        "--backend-config",
        f"path={answers}",
        "--max-regenerations",
        "1",
    )
    assert r.code == 1
    assert "FAIL-SAFE" in r.out and "p0 Standby Area" in r.out
    assert "reagent supplier p2" in r.out and "mutual exclusion" in r.out


def test_every_verify_example_in_help_and_docs_gets_the_verdict_it_claims(cli):
    import re

    from mrta.runtime.cli import EXAMPLES

    from .conftest import ROOT

    help_text = cli("verify", "--help").out
    sources = [
        help_text,
        EXAMPLES,
        *(p.read_text() for p in (ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")))),
    ]
    pattern = re.compile(r'mrta verify (\S+) --region (\S+) --ltl "([^"]+)"([^\n]*)')
    found = 0
    for text in sources:
        for world, region, formula, rest in pattern.findall(text):
            r = cli("verify", str(ROOT / world), "--region", region, "--ltl", formula)
            expected = 1 if "rejected" in rest else 0
            assert r.code == expected, (world, region, formula, r.out)
            found += 1
    assert found >= 4


# --- a slow model: progress, deadline, N_m on every command (issue 23) -------------------


def test_infer_shows_progress_while_it_waits_and_keeps_the_models_text_out_of_the_prompts(cli):
    from .fake_llm import fake_llm

    with fake_llm("I cannot help with that.") as url:
        r = cli(
            "infer",
            str(CHEMLAB),
            "--region",
            "p1",
            "--no-cache",
            "--backend",
            "openai",
            "--backend-config",
            f"base_url={url}/v1",
            "--backend-config",
            "model=tiny",
            "--max-regenerations",
            "1",
            "--deadline",
            "20",
        )
    assert r.code == 1
    assert "… attempt 1: asking openai" in r.err and "… attempt 2: (no formula) rejected after" in r.err
    # The report shows the model's answer; the reason (which the next prompt carries) does not.
    assert "answer: 'I cannot help with that.'" in r.out
    assert "no LTL formula found in an answer of 24 characters" in r.out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--deadline", "0"], "--deadline"),
        (["--max-regenerations", "-1"], "must be 0 or more"),
    ],
)
def test_run_takes_deadline_and_max_regenerations_and_checks_them_before_starting(cli, args, message):
    r = cli("run", str(CHEMLAB), *args, "--timeout", "5")
    assert r.code == 2 and message in r.err and "unrecognized" not in r.err, r.err


def test_run_passes_deadline_and_max_regenerations_to_the_inference_process(monkeypatch, cli):
    import mrta.runtime.run as run_module

    seen = {}

    def fake_run(world, launch, **kw):
        seen["args"] = next(p.args for p in launch.process if p.kind == "infer")
        return 0

    monkeypatch.setattr(run_module, "run", fake_run)
    r = cli("run", str(CHEMLAB), "--deadline", "240", "--max-regenerations", "1")
    assert r.code == 0, r.err
    args = seen["args"]
    assert args[args.index("--deadline") + 1] == "240.0" and args[args.index("--max-regenerations") + 1] == "1"


def test_bench_inference_measures_any_backend_beside_both_baselines_and_the_paper(cli):
    r = cli("bench", "inference", "--repeat", "1", "--backend", "mimic", "--json")
    assert r.code == 0, r.err
    doc = json.loads(r.out)["inference"]
    assert set(doc["methods"]) == {"mimic", "rule_based", "heuristic"}
    text = cli("bench", "inference", "--repeat", "1", "--backend", "mimic", "--max-regenerations", "0").out
    assert "mimic (w/o regeneration)" in text and "heuristic" in text
    for paper_row in ("Rule-based Method", "Heuristic Optimization", "Ours (GPT-4o)"):
        assert paper_row in text
