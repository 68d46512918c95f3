"""The demo runs end to end on a small room; the report holds the six tables and the figures; its numbers
are those the API returns for the same seed."""
import pytest

from panok_cv.cli import main
from panok_cv.datasets import simulate_room
from panok_cv.pipeline import run_paper_pipeline
from panok_cv.report import fmt

SEED, CHECKS = 31, 60


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "-o", str(out), "--seed", str(SEED), "--check-points", str(CHECKS), "--quick"]) == 0
    return out, (out / "report.md").read_text()


def test_report_has_tables_and_figures(demo):
    out, text = demo
    for k in range(1, 7):
        assert f"### Table {k}." in text
    assert "## Against the paper's claims" in text
    figs = sorted(p.name for p in out.glob("*.png"))
    assert len(figs) >= 8
    for name in figs:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
        assert f"]({name})" in text


def test_report_numbers_equal_the_api(demo):
    _, text = demo
    res = run_paper_pipeline(simulate_room(SEED, n_check=CHECKS))
    c, k = res.conventional, res.kmeans
    expected = [fmt(c.affine3d_rmse), fmt(k.affine3d_rmse), fmt(c.dlt_rms_mm), fmt(k.dlt_rms_mm),
                fmt(c.iop["x0"]), fmt(k.iop["L"]), fmt(c.eop["X0"]), fmt(k.eop["kappa"]),
                fmt(c.dlt_L[0], 6), fmt(k.dlt_parameter_rmse[10], 6), fmt(c.svd_singular_values[0]),
                fmt(res.claims["affine3d_improvement_pct"], 1), fmt(res.claims["L_difference"], 6)]
    for name, m in res.models.items():
        expected += [fmt(m["heldout_rms_px"], 3), fmt(m["cv_rms_px"], 3)]
    for s in expected:
        assert s in text, s
    # the paper's claims section names its numbers
    for paper in ("88.4", "84.6", "109", "0.4486"):
        assert paper in text
    # every registered model is in the held-out table, the rig model best
    best = min(res.models, key=lambda n: res.models[n]["heldout_rms_px"])
    assert best == "ladybug-rig" and res.models[best]["heldout_rms_px"] < 0.6
