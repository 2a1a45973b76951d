"""The committed generated module is what its generator script produces (needs sympy; slow)."""

from __future__ import annotations

import pathlib

import pytest


@pytest.mark.slow
def test_generated_module_is_up_to_date(tmp_path, monkeypatch):
    pytest.importorskip("sympy")
    from ddp_baseline.codegen import generate_derivatives as g

    committed = (pathlib.Path(g.__file__).resolve().parents[1] / "_generated_rhs.py").read_text()
    out = tmp_path / "_generated_rhs.py"
    monkeypatch.setattr(g, "output_path", lambda: out)
    g.main()
    assert out.read_text() == committed
