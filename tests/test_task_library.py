"""The task library (section III-D): a repeated issue costs no model call."""

from __future__ import annotations

import json
import sqlite3

from mrta.core.inference import GenerationRequest, Inference, MemoryTaskLibrary
from mrta.core.loader import apply_overrides
from mrta.plugins.backends.symbolic import SymbolicBackend
from mrta.runtime.task_library import SqliteTaskLibrary, default_path

from .test_verify import TABLE_III


class Counting(SymbolicBackend):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def generate(self, request: GenerationRequest) -> str:
        self.calls += 1
        return super().generate(request)


def s2(chemlab, *extra):
    sets, thresholds = TABLE_III["S2"]
    return apply_overrides(chemlab, [*sets, *extra], thresholds)


def test_second_infer_of_the_same_signature_costs_no_call(chemlab):
    backend, library = Counting(), MemoryTaskLibrary()
    inference = Inference(s2(chemlab), backend=backend, library=library)
    first = inference.infer(s2(chemlab).initial_state(), "p4")
    # Different amounts, same kind of trouble: same signature.
    other = s2(chemlab, "p4.reagent=3")
    second = Inference(other, backend=backend, library=library).infer(other.initial_state(), "p4")
    assert backend.calls == 1
    assert not first.from_library and second.from_library
    assert second.formula == first.formula and second.attempts[0].phase == "library"
    assert second.regenerations == 0 and len(library) == 1


def test_library_survives_reopening(chemlab, tmp_path):
    path = tmp_path / "tasks.sqlite"
    world = s2(chemlab)
    with SqliteTaskLibrary(path) as library:
        backend = Counting()
        Inference(world, backend=backend, library=library).infer(world.initial_state(), "p4")
        assert backend.calls == 1
    with SqliteTaskLibrary(path) as library:
        backend = Counting()
        result = Inference(world, backend=backend, library=library).infer(world.initial_state(), "p4")
        assert backend.calls == 0 and result.from_library
        [(site, signature, formula, hits)] = library.entries()
        assert (site, signature, formula, hits) == ("chemlab", "p4:+reagent,+water", result.formula, 1)
    rows = sqlite3.connect(path).execute("SELECT site, signature FROM tasks").fetchall()
    assert rows == [("chemlab", "p4:+reagent,+water")]


def test_a_cached_task_that_no_longer_fits_is_reverified_and_replaced(chemlab):
    library = MemoryTaskLibrary()
    world = s2(chemlab)
    # Now 6 L of water are missing and the reservoir spares 4 L: the converter is needed.
    short = s2(chemlab, "p4.water=2")
    backend = Counting()
    inference = Inference(short, backend=backend, library=library)
    library.store("chemlab", "p4:+reagent,+water", "F(p7 & F(p2 & F p4))", inference.source)
    result = inference.infer(short.initial_state(), "p4")
    assert backend.calls == 1 and not result.from_library and result.ok
    assert result.attempts[0].phase == "library" and any("converter p6" in r for r in result.attempts[0].reasons)
    assert "p6" in library.lookup("chemlab", "p4:+reagent,+water", inference.source)
    assert world.site.name == "chemlab"


def test_rejected_formula_is_not_taken_from_the_library(chemlab):
    library, world = MemoryTaskLibrary(), s2(chemlab)
    cached = Inference(world, library=library).infer(world.initial_state(), "p4").formula
    backend = Counting()
    result = Inference(world, backend=backend, library=library).infer(
        world.initial_state(), "p4", feedback=["no reagent carrier free"], rejected=[cached]
    )
    assert backend.calls == 1 and not result.from_library and result.formula != cached


def test_default_path_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("MRTA_TASK_LIBRARY", str(tmp_path / "x.sqlite"))
    assert default_path() == tmp_path / "x.sqlite"
    monkeypatch.delenv("MRTA_TASK_LIBRARY")
    assert default_path().parts[-3:] == (".cache", "mrta", "tasks.sqlite")


def _infer(cli, *extra):
    result = cli("infer", "examples/chemlab", "--region", "p4", "--set", "p4.reagent=2", "--json", *extra)
    assert result.code == 0, result.err
    return json.loads(result.out)


def test_cli_caches_and_no_cache_bypasses(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("MRTA_TASK_LIBRARY", str(tmp_path / "env.sqlite"))
    from .conftest import ROOT

    monkeypatch.chdir(ROOT)
    lib = str(tmp_path / "cli.sqlite")
    assert _infer(cli, "--library", lib)["from_library"] is False
    assert _infer(cli, "--library", lib)["from_library"] is True
    assert _infer(cli, "--library", lib, "--no-cache")["from_library"] is False
    # The environment variable is the default location.
    assert _infer(cli)["from_library"] is False
    assert _infer(cli)["from_library"] is True
    assert (tmp_path / "env.sqlite").exists()


def test_the_library_never_answers_for_another_backend_model_or_prompt_set(chemlab, tmp_path):
    from mrta.core.inference import Backend

    world = s2(chemlab)

    class Other(Counting):
        model = "model-b"

    path = tmp_path / "tasks.sqlite"
    with SqliteTaskLibrary(path) as library:
        first = Inference(world, backend=Counting(), library=library)
        first.infer(world.initial_state(), "p4")
        for backend in (Other(), Counting()):
            prompts = "default" if isinstance(backend, Other) else _Prompts()
            assert isinstance(backend, Backend)
            again = Inference(world, backend=backend, library=library, prompt_set=prompts)
            result = again.infer(world.initial_state(), "p4")
            assert backend.calls == 1 and not result.from_library, again.source
        # Three writers, three rows: one formula per (site, signature, source).
        assert len(library.entries()) == 3


class _Prompts:
    def render(self, kind, world, state, issue, attempts, formula=None):
        from mrta.core import registry

        return registry.lookup("prompt_set", "default").render(kind, world, state, issue, attempts, formula)


def test_a_library_from_before_sources_is_migrated_and_its_rows_answer_for_no_backend(chemlab, tmp_path):
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.execute(
        "CREATE TABLE tasks (site TEXT NOT NULL, signature TEXT NOT NULL, formula TEXT NOT NULL, "
        "stored REAL NOT NULL, hits INTEGER NOT NULL DEFAULT 0, PRIMARY KEY (site, signature))"
    )
    db.execute("INSERT INTO tasks VALUES ('chemlab', 'p4:+reagent,+water', 'F(p7 & F(p2 & F p4))', 0, 0)")
    db.commit()
    db.close()
    world = s2(chemlab)
    with SqliteTaskLibrary(path) as library:
        backend = Counting()
        result = Inference(world, backend=backend, library=library).infer(world.initial_state(), "p4")
        assert backend.calls == 1 and not result.from_library
        assert len(library.entries()) == 2
