"""Tests of granshear.report and ``granshear report``: every figure is in the HTML."""

import base64
import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from granshear.cli import main
from granshear.dem.report import VALIDATION_FIGURES, default_validation_folder
from granshear.errors import InputDataError, OutputExistsError
from granshear.fit import fit_document, fit_scaling, fit_two_region, synthetic_profiles
from granshear.io import sidecar_path, to_jsonable
from granshear.report import FIGURES, make_report

PAPER = dict(delta=4.7, y_w=2.8, beta=1.75, height=16.0)
PNG = b"\x89PNG\r\n\x1a\n"


class _Images(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images = {}

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            a = dict(attrs)
            self.images[a.get("alt")] = a.get("src", "")


@pytest.fixture(autouse=True)
def _strict_floats():
    with np.errstate(all="raise", under="ignore"):
        yield


@pytest.fixture
def inputs(tmp_path, rng):
    df = synthetic_profiles(**PAPER, sigma_v=0.01, sigma_dv=0.003, rng=rng)
    p = tmp_path / "profiles.csv"
    df.to_csv(p, index=False)
    fit = fit_two_region(df, height=16, profile_y_w=True)
    doc = to_jsonable(fit_document(fit, fit_scaling(df, height=16, two_region=fit)))
    f = tmp_path / "fit.json"
    f.write_text(json.dumps(doc))
    return df, doc, p, f


def _expected():
    return list(FIGURES)


def test_report_holds_every_figure(tmp_path, inputs):
    df, doc, _, _ = inputs
    out = tmp_path / "rep"
    rep = make_report(df, doc, out)
    parser = _Images()
    parser.feed((out / "report.html").read_text())
    assert set(parser.images) == set(_expected()) == set(rep.figures)
    for name, src in parser.images.items():
        assert src.startswith("data:image/png;base64,"), name
        data = base64.b64decode(src.split(",", 1)[1])
        assert data.startswith(PNG), name
        png = out / f"{name}.png"
        assert png.exists() and png.read_bytes() == data, name
        assert sidecar_path(png).exists()
    assert sidecar_path(out / "report.html").exists()
    html = (out / "report.html").read_text()
    for k in ("delta", "y_w", "beta", "alpha", "y_w interval"):
        assert f"<td>{k}</td>" in html
    assert "no closure given" in html  # the default flow-curve closure is stated


def test_report_figures_without_flow_curve_are_always_there(tmp_path, inputs):
    df, doc, _, _ = inputs
    rep = make_report(df, doc, tmp_path / "rep")
    for name in ("fig2_velocity", "fig3_fluctuation", "fig9_scaling", "residuals"):
        assert (tmp_path / "rep" / f"{name}.png").exists()
        assert name in rep.figures


def test_report_refuses_overwrite(tmp_path, inputs):
    df, doc, _, _ = inputs
    make_report(df, doc, tmp_path / "rep")
    before = (tmp_path / "rep" / "report.html").read_text()
    with pytest.raises(OutputExistsError, match="--force"):
        make_report(df, doc, tmp_path / "rep")
    assert (tmp_path / "rep" / "report.html").read_text() == before
    make_report(df, doc, tmp_path / "rep", force=True)


def test_report_cli(tmp_path, inputs, capsys):
    _, _, p, f = inputs
    out = tmp_path / "cli_rep"
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(out),
                 "--validation", "none"]) == 0
    parser = _Images()
    parser.feed((out / "report.html").read_text())
    assert len(parser.images) == len(_expected())
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_report_cli_with_closure_file(tmp_path, inputs):
    _, _, p, f = inputs
    toml = tmp_path / "closure.toml"
    toml.write_text("[closure]\nbeta = 1.75\neps0 = 0.05\nell = 8.0\n")
    out = tmp_path / "rep"
    assert main(["report", "--profiles", str(p), "--fit", str(f), "--closure", str(toml),
                 "-o", str(out)]) == 0
    meta = json.loads(sidecar_path(out / "report.html").read_text())
    assert meta["diagnostics"]["flow_curve"]["closure"]["eps0"] == 0.05
    assert (out / "flow_curve.png").exists()


def test_report_bad_inputs(tmp_path, inputs, capsys):
    df, doc, p, f = inputs
    with pytest.raises(InputDataError, match=r"lacks key\(s\) \['beta'"):
        make_report(df, {k: v for k, v in doc.items() if k != "beta"}, tmp_path / "r1")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["report", "--profiles", str(p), "--fit", str(bad), "-o",
                 str(tmp_path / "r2")]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert main(["report", "--profiles", str(p), "--fit", str(f), "--closure",
                 str(tmp_path / "none.toml"), "-o", str(tmp_path / "r3")]) == 2
    assert "not found" in capsys.readouterr().err
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()


def test_report_without_flow_curve_model_says_why(tmp_path, inputs, monkeypatch):
    import granshear.model

    monkeypatch.delattr(granshear.model, "flow_curve", raising=False)
    df, doc, _, _ = inputs
    rep = make_report(df, doc, tmp_path / "rep")
    assert "flow_curve" in rep.skipped and "no flow curve" in rep.skipped["flow_curve"]
    parser = _Images()
    parser.feed((tmp_path / "rep" / "report.html").read_text())
    assert set(parser.images) == set(FIGURES) - {"flow_curve"}
    assert not (tmp_path / "rep" / "flow_curve.png").exists()


VALIDATION = Path(__file__).resolve().parents[1] / "docs" / "validation"


def test_report_validation_section_holds_every_dem_figure(tmp_path, inputs):
    """The particle-simulation section: every dem_* figure embedded and written, and
    its table quoting the committed DEM and model numbers."""
    df, doc, _, _ = inputs
    out = tmp_path / "rep"
    rep = make_report(df, doc, out, validation=VALIDATION)
    parser = _Images()
    page = (out / "report.html").read_text()
    parser.feed(page)
    assert set(VALIDATION_FIGURES) <= set(parser.images)
    assert set(parser.images) == set(_expected()) | set(VALIDATION_FIGURES)
    for name in VALIDATION_FIGURES:
        png = out / f"{name}.png"
        assert png.read_bytes().startswith(PNG) and sidecar_path(png).exists()
        assert name in rep.figures
    assert "The model against a particle simulation (LAMMPS)" in page
    side = json.loads((VALIDATION / "model_body_force.csv.meta.json").read_text())["diagnostics"]
    assert f"{side['dem']['friction_moving_wall']:.3g}" in page
    assert f"{side['model_symmetric']['friction_moving_wall']:.3g}" in page
    assert "no steady state" in page  # annular, identical walls


def test_report_validation_with_missing_tables_says_which(tmp_path, inputs):
    df, doc, _, _ = inputs
    partial = tmp_path / "val"
    partial.mkdir()
    for suffix in (".csv", ".csv.meta.json"):
        name = "model_annular" + suffix
        (partial / name).write_bytes((VALIDATION / name).read_bytes())
    rep = make_report(df, doc, tmp_path / "rep", validation=partial)
    assert set(rep.skipped) == {"dem_flow_curve", "dem_viscosity", "dem_body_force",
                                "dem_restitution", "dem_gravity_flow_curve",
                                "dem_gravity_stick_slip"}
    assert "flow_curve.csv not in" in rep.skipped["dem_flow_curve"]
    assert "dem_annular" in rep.figures
    assert not (tmp_path / "rep" / "dem_flow_curve.png").exists()


def test_report_validation_bad_folder(tmp_path, inputs, capsys):
    df, doc, p, f = inputs
    with pytest.raises(InputDataError, match="validation: .* is not a folder"):
        make_report(df, doc, tmp_path / "r1", validation=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(tmp_path / "r2"),
                 "--validation", str(tmp_path / "empty")]) == 2
    assert "holds none of" in capsys.readouterr().err
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()


def test_report_cli_finds_the_source_tree_validation(tmp_path, inputs):
    """``--validation auto`` uses docs/validation of the source tree the imported granshear
    comes from (an editable install of a clone, or PYTHONPATH=src), and leaves the section
    out for an installed copy; the default leaves it out (a user's report has no
    particle-simulation section unless asked, issue 12 item 13)."""
    import granshear

    tree = Path(granshear.__file__).resolve().parents[2] / "docs" / "validation"
    found = default_validation_folder()
    assert found == (tree if (tree / "flow_curve.csv").exists() else None)
    _, _, p, f = inputs
    plain = tmp_path / "plain"
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(plain)]) == 0
    assert not (plain / "dem_flow_curve.png").exists()
    assert "LAMMPS" not in (plain / "report.html").read_text()
    out = tmp_path / "rep"
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(out),
                 "--validation", "auto"]) == 0
    assert str(tree.parent) not in (out / "report.html").read_text()  # no absolute path
    meta = json.loads(sidecar_path(out / "report.html").read_text())
    assert (out / "dem_flow_curve.png").exists() == (found is not None)
    assert ("dem_annular" in meta["diagnostics"]["figures"]) == (found is not None)


@pytest.mark.parametrize("key, value", [("delta", 1e300), ("delta", -4.7), ("y_w", 17.0),
                                        ("y_w", -0.1), ("beta", 0.2), ("beta", 1e6),
                                        ("height", 0.0)])
def test_report_refuses_a_fit_outside_the_fits_own_range(tmp_path, inputs, capsys, key, value):
    """A fit.json edited to a value granshear fit cannot return (delta 1e300 drew a report
    with exit 0) is one --fit line and exit 2, nothing written; the fit's own numbers pass."""
    df, doc, p, f = inputs
    bad = tmp_path / "edited.json"
    bad.write_text(json.dumps({**doc, key: value}))
    out = tmp_path / "r"
    assert main(["report", "--profiles", str(p), "--fit", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    # (a warning that the edited copy has no sidecar may come first)
    assert key in err.strip().splitlines()[-1] and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(InputDataError, match=key):
        make_report(df, {**doc, key: value}, tmp_path / "r2")
    assert main(["report", "--profiles", str(p), "--fit", str(f), "-o", str(tmp_path / "ok")]) == 0


def test_report_with_undetermined_errors_says_so(tmp_path, inputs):
    # fit.json holds null for an error the data did not determine (helper session 24):
    # the report, its figures and tables must say so rather than fail on None
    df, doc, _, _ = inputs
    doc = json.loads(json.dumps(doc))
    doc["stderr"]["beta"] = doc["stderr"]["alpha"] = doc["stderr"]["U"] = None
    doc["scaling"]["stderr"]["alpha"] = doc["scaling"]["stderr"]["beta"] = None
    rep = make_report(df, doc, tmp_path / "rep")
    assert "fig9_scaling" in rep.figures
    html = (tmp_path / "rep" / "report.html").read_text()
    assert "n/a" in html  # the beta row's error
