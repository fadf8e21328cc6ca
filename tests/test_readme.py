"""The README's field reference is generated from the schemas and must not be stale."""

from __future__ import annotations

from sculpt.core import schemadoc
from tests.conftest import ROOT


def test_reference_is_current():
    text = (ROOT / "README.md").read_text()
    assert schemadoc.BEGIN in text, "README has no generated reference: run make docs"
    assert schemadoc.splice(text) == text, "README reference is stale: run make docs"


def test_reference_lists_every_design_field():
    ref = schemadoc.reference("sculpt.design")
    for name in ("mesh", "units", "fit_size", "overlap_rings", "strokes", "patches", "tool",
                 "corners", "distribution", "n_paths", "style", "blade"):
        assert f"`{name}`" in ref
    assert "With `kind: \"power\"`" in ref


def test_makefile_and_ci_run_the_readme_test_command():
    assert "make test" in (ROOT / "README.md").read_text()
    assert "make test" in (ROOT / ".ci" / "run").read_text()
    assert "make pipeline" in (ROOT / "README.md").read_text()
