"""Dataset registry, mirror and download behaviour; loaders on bad input."""

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from neckjax.io import datasets as D
from neckjax.io.arcgen import read_pointwise_avg, read_response_curves
from neckjax.io.fsu import read_nightingale2007, read_panjabi2001
from neckjax.io.safer import read_safer_csv

MIRROR = Path(os.environ.get("NECKJAX_DATA_MIRROR", "NECKJAX_DATA_MIRROR-unset"))  # conftest.py


def test_registry_matches_the_mirror_sums():
    sums = {}
    for line in (MIRROR / "SHA256SUMS").read_text().splitlines():
        h, name = line.split("  ", 1)
        sums[name.strip()] = h
    reg = {f"{d.name}/raw/{f.name}": f.sha256 for d in D.DATASETS.values() for f in d.files}
    assert reg == sums


def test_urls_are_pinned_to_commits():
    for d in D.DATASETS.values():
        for f in d.files:
            assert f.url.startswith("https://raw.githubusercontent.com/")
            assert ("3c1aa1724ddaf74ca95eec1fd00f22d8ee3eb386" in f.url
                    or "c6b2675d73fa6ff0f14363f0d31c77d22a121835" in f.url)
            assert " " not in f.url


def test_fetch_from_mirror_verifies_and_reads_in_place():
    p = D.fetch("stemper2004-rear", "1.8ms.csv")
    assert p == MIRROR / "stemper2004-rear/raw/1.8ms.csv"
    assert len(D.fetch_all("nbdl-frontal-15g")) == 22


def test_info_has_provenance():
    txt = D.dataset("kang2018-headneck").info()
    for word in ("origin", "licence", "Apache-2.0", "units", "frame", "caveats", "J211"):
        assert word in txt


def _fake_mirror(tmp_path, corrupt=None, drop=None):
    m = tmp_path / "mirror"
    src = MIRROR / "stemper2004-rear" / "raw"
    dst = m / "stemper2004-rear" / "raw"
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.name != drop:
            shutil.copy(f, dst / f.name)
    if corrupt:
        (dst / corrupt).chmod(0o644)
        with open(dst / corrupt, "ab") as fh:
            fh.write(b"x")
    return m


def test_mirror_hash_mismatch(tmp_path, monkeypatch):
    monkeypatch.setenv("NECKJAX_DATA_MIRROR", str(_fake_mirror(tmp_path, corrupt="1.8ms.csv")))
    with pytest.raises(D.DataHashError, match=r"1\.8ms\.csv.*does not match.*sha256"):
        D.fetch("stemper2004-rear", "1.8ms.csv")


def test_mirror_missing_file_says_how_to_provide_it(tmp_path, monkeypatch):
    monkeypatch.setenv("NECKJAX_DATA_MIRROR", str(_fake_mirror(tmp_path, drop="1.8ms.csv")))
    with pytest.raises(D.DataNotFoundError) as err:
        D.fetch("stemper2004-rear", "1.8ms.csv")
    msg = str(err.value)
    assert "stemper2004-rear/raw/1.8ms.csv" in msg and "NECKJAX_DATA_MIRROR" in msg
    assert "https://raw.githubusercontent.com/saferhbm/validation/" in msg


def test_unknown_names():
    with pytest.raises(KeyError, match="unknown dataset"):
        D.fetch("nope", "x")
    with pytest.raises(KeyError, match="has no file"):
        D.fetch("stemper2004-rear", "x.csv")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.delenv("NECKJAX_DATA_MIRROR", raising=False)
    monkeypatch.setenv("NECKJAX_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _files_in(path):
    return sorted(p for p in Path(path).rglob("*") if p.is_file()) if Path(path).exists() else []


def test_download_with_wrong_bytes_leaves_nothing_in_cache(cache):
    def bad_downloader(url, output_file, pooch_):
        Path(output_file).write_bytes(b"not the published file")

    with pytest.raises(D.DataHashError, match=r"1\.8ms\.csv.*nothing was stored"):
        D.fetch("stemper2004-rear", "1.8ms.csv", downloader=bad_downloader)
    assert _files_in(cache) == []


def test_download_without_network_is_a_clear_error(cache):
    def offline(url, output_file, pooch_):
        raise ConnectionError("network is unreachable")

    with pytest.raises(D.DataNotFoundError, match=r"could not download.*1\.8ms\.csv.*NECKJAX_DATA_MIRROR"):
        D.fetch("stemper2004-rear", "1.8ms.csv", downloader=offline)
    assert _files_in(cache) == []


def test_download_good_bytes_is_cached(cache):
    calls = []

    def good(url, output_file, pooch_):
        calls.append(url)
        shutil.copy(MIRROR / "stemper2004-rear/raw/1.8ms.csv", output_file)

    p = D.fetch("stemper2004-rear", "1.8ms.csv", downloader=good)
    assert p == cache / "stemper2004-rear/raw/1.8ms.csv" and p.is_file()
    assert D.fetch("stemper2004-rear", "1.8ms.csv", downloader=good) == p
    assert len(calls) == 1  # second call served from the cache


# ---- loaders on bad input ------------------------------------------------------------------------
def test_corrupt_mat(tmp_path):
    f = tmp_path / "bad.mat"
    src = (MIRROR / "nbdl-frontal-15g/raw/NBDL 15g Frontal - T1 XAccel.mat").read_bytes()
    f.write_bytes(src[:300])
    with pytest.raises(ValueError, match="bad.mat.*not a readable MATLAB"):
        read_response_curves(f)
    g = tmp_path / "wrong.mat"
    from scipy.io import savemat

    savemat(g, {"something": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="no 'responseCurves'.*unsupported layout"):
        read_response_curves(g)
    with pytest.raises(ValueError, match="missing"):
        read_pointwise_avg(g)
    savemat(g, {"pointAvg": np.zeros((3, 3)), "innerCorr": np.zeros((3, 2)),
                "outerCorr": np.zeros((3, 2))})
    with pytest.raises(ValueError, match=r"n x 2"):
        read_pointwise_avg(g)


@pytest.mark.parametrize(
    "text, match",
    [
        ("a;b;c\n1;2;3\n4;5;6\n", "even number"),
        ("t;y\n1;2\n3;oops\n", "malformed number 'oops'"),
        ("t;y\n1;2\n;\n3;4\n", "gap"),
        ("no separators here\n", "not a semicolon"),
        ("t;y\n", "header only"),
    ],
)
def test_corrupt_safer_csv(tmp_path, text, match):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        read_safer_csv(f)
    assert "bad.csv" in str(err.value)


def test_unsupported_corridor_layout():
    side = read_safer_csv(MIRROR / "kang2018-headneck/raw/side.csv")
    assert side["ccorr_mom1/1"].kind == "path"  # a moment-rotation loop
    with pytest.raises(ValueError, match="unsupported corridor layout"):
        side["ccorr_mom1/1"].bounds()
    with pytest.raises(ValueError, match="unsupported corridor layout"):
        side["rotx/1"].bounds()  # an individual curve, not an outline


def test_safer_layouts():
    st = read_safer_csv(MIRROR / "stemper2004-rear/raw/1.8ms.csv")
    assert list(st) == ["C23/corr", "C34/corr", "C45/corr", "C56/corr", "C67/corr",
                        "HT1/angle", "HT1/Retraction"]
    assert all(s.closed for s in st.values())
    t, lo, hi = st["HT1/angle"].bounds()
    assert np.all(lo <= hi) and t[0] < 1 and t[-1] > 125  # ms
    assert 40 < hi.max() < 70  # head-T1 extension corridor up to ~55 deg
    front = read_safer_csv(MIRROR / "kang2018-headneck/raw/front.csv")
    assert front["rot_y"].closed and front["acc_x"].closed
    side = read_safer_csv(MIRROR / "kang2018-headneck/raw/side.csv")
    assert side["rotx/1"].kind == "curve" and side["rotx/2"].kind == "curve"


def test_fsu_tables():
    n = read_nightingale2007(MIRROR / "fsu-moment-angle/raw/nightingale2007_test.csv")
    assert len(n) == 18
    c = n[("C4-C5", "flexion", "average")]
    assert c.moment.max() == pytest.approx(3.5, abs=0.1)
    assert np.all(np.diff(c.angle) > 0) and c.angle.max() > 0
    e = n[("C4-C5", "extension", "average")].to_model()
    assert e.moment.max() > 3 and e.angle.max() > 0  # extension positive in the model
    p = read_panjabi2001(MIRROR / "fsu-moment-angle/raw/panjabi2001_flexion-extension.csv",
                         "flexion-extension")
    assert sorted(p) == [f"C{i}-C{i + 1}" for i in range(7)]
    assert p["C0-C1"].moment.max() == pytest.approx(1.0, abs=0.02)
    with pytest.raises(ValueError, match="does not state the sign"):
        p["C0-C1"].to_model()


# ---- CLI -----------------------------------------------------------------------------------------
def test_cli_data(capsys):
    from neckjax.cli.main import main

    assert main(["data", "list"]) == 0
    out = capsys.readouterr().out
    assert "nbdl-frontal-15g" in out
    assert ("source: mirror" in out) == (D.mirror_dir() is not None)  # else: the download cache
    assert main(["data", "info", "stemper2004-rear"]) == 0
    assert "Apache-2.0" in capsys.readouterr().out
    assert main(["data", "fetch", "kang2018-headneck"]) == 0
    assert "7 files of kang2018-headneck present and hash-checked" in capsys.readouterr().out
    assert main(["data", "info", "nope"]) == 2
    assert "unknown dataset 'nope'" in capsys.readouterr().err


def test_cli_data_fetch_hash_mismatch(tmp_path, monkeypatch, capsys):
    from neckjax.cli.main import main

    monkeypatch.setenv("NECKJAX_DATA_MIRROR", str(_fake_mirror(tmp_path, corrupt="1.8ms.csv")))
    assert main(["data", "fetch", "stemper2004-rear"]) == 2
    assert "1.8ms.csv does not match the registry" in capsys.readouterr().err
