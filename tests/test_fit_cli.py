"""Tests of ``granshear fit`` through ``granshear.cli.main``."""

import json

import numpy as np
import pytest

from granshear.cli import main
from granshear.fit import synthetic_profiles
from granshear.io import sidecar_path

PAPER = dict(delta=4.7, y_w=2.8, beta=1.75, height=16.0)
KEYS = {"delta", "y_w", "beta", "alpha", "stderr", "covariance", "chi2_dof", "residuals",
        "scaling", "warnings", "metadata"}


@pytest.fixture
def profiles_csv(tmp_path, rng):
    df = synthetic_profiles(**PAPER, sigma_v=0.01, sigma_dv=0.003, rng=rng)
    df["dv_par"] = 1.3 * df["dv_perp"]  # the paper's anisotropy, Fig. 5
    df["dv_par_err"] = 1.3 * df["dv_perp_err"]
    df.loc[len(df) - 1, ["v", "dv_perp"]] = np.nan  # an unresolved bin
    p = tmp_path / "profiles.csv"
    df.to_csv(p, index=False)
    return p


def test_fit_writes_fit_json_with_the_required_keys(tmp_path, profiles_csv):
    out = tmp_path / "fit.json"
    assert main(["fit", str(profiles_csv), "--height", "16", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert KEYS <= set(doc)
    assert set(doc["stderr"]) >= {"delta", "y_w", "beta", "alpha"}
    assert doc["covariance"]["names"] == ["delta", "y_w", "beta", "U", "A"]
    assert np.shape(doc["covariance"]["matrix"]) == (5, 5)
    assert doc["delta"] == pytest.approx(4.7, rel=0.1)
    assert doc["beta"] == pytest.approx(1.75, rel=0.1)
    assert len(doc["residuals"]["v"]) == len(doc["residuals"]["y"]) == 31  # one bin dropped
    s = doc["scaling"]
    assert {"alpha", "beta", "stderr", "fit_range"} <= set(s)
    assert s["fit_range"]["y_min"] >= doc["y_w"]
    assert any("dropped 1 bin" in w for w in doc["warnings"])
    assert "numpy" in doc["metadata"]["versions"]
    assert doc["bin_width"] == 0.5  # auto: the spacing of the synthetic bins
    iv = doc["y_w_interval"]
    assert iv["lo"] < doc["y_w"] < iv["hi"]
    meta = json.loads(sidecar_path(out).read_text())
    assert meta["parameters"]["height"] == 16.0
    assert "versions" in meta


def test_fit_refuses_to_overwrite_without_force(tmp_path, profiles_csv, capsys):
    out = tmp_path / "fit.json"
    out.write_text("keep me")
    assert main(["fit", str(profiles_csv), "--height", "16", "-o", str(out)]) == 2
    assert out.read_text() == "keep me"
    assert "--force" in capsys.readouterr().err
    assert main(["fit", str(profiles_csv), "--height", "16", "-o", str(out), "--force"]) == 0
    assert "delta" in json.loads(out.read_text())


def test_fit_parallel_fluctuation(tmp_path, profiles_csv):
    out = tmp_path / "fit_par.json"
    assert main(["fit", str(profiles_csv), "--height", "16", "--fluctuation", "par",
                 "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["fluctuation"] == "par"
    assert doc["A"] == pytest.approx(0.13, rel=0.05)


def test_fit_without_error_columns_says_so(tmp_path, rng):
    df = synthetic_profiles(**PAPER, rng=rng, errors=False)
    p = tmp_path / "noerr.csv"
    df.to_csv(p, index=False)
    out = tmp_path / "fit.json"
    assert main(["fit", str(p), "--height", "16", "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert any("no standard errors for 'v'" in w for w in doc["warnings"])
    assert doc["noise_model"]["v"].startswith("estimated")


@pytest.mark.parametrize("argv_tail, message", [
    (["--height", "8"], "outside [0, height]"),
    (["--height", "-1"], "height must be finite and > 0"),
    (["--height", "16", "--bin-width", "wide"], "--bin-width must be a number"),
    (["--height", "16", "--bin-width", "-1"], "bin_width must be finite and >= 0"),
])
def test_fit_bad_input_exits_2_with_a_message(tmp_path, profiles_csv, capsys, argv_tail,
                                              message):
    out = tmp_path / "fit.json"
    assert main(["fit", str(profiles_csv), *argv_tail, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_fit_missing_file_and_bad_suffix(tmp_path, profiles_csv, capsys):
    assert main(["fit", str(tmp_path / "none.csv"), "--height", "16", "-o",
                 str(tmp_path / "f.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["fit", str(profiles_csv), "--height", "16", "-o", str(tmp_path / "f.txt")]) == 2
    assert "must end in .json" in capsys.readouterr().err
