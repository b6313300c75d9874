"""data/: the dataset registry and the literature tables are data files read by the code, and the
results are bit-identical to the former Python literals."""

import json
from pathlib import Path

import pytest

import neckjax as nj
from neckjax.metrics import injury
from neckjax.core.resources import shipped_dir
from neckjax.io import datasets as D

FIX = Path(__file__).parent / "fixtures" / "thesis_params_before_data_tables.json"


def test_thesis_parameter_sets_are_bit_identical_to_the_python_tables():
    """sagittal()/frontal() from data/thesis_tables.toml equal the sets written before the tables
    moved out of the code (tests/fixtures/thesis_params_before_data_tables.json: JSON floats
    round-trip exactly). Fields added after the snapshot (the muscle leaves of the active neck,
    which are not thesis-table values) are not part of the comparison. A regression check: the
    snapshot was written by neckjax itself, so it proves only that nothing changed in the move."""
    ref = json.loads(FIX.read_text())
    for name, params in (("sagittal", nj.sagittal()), ("frontal", nj.frontal())):
        d, r = params.to_dict(), ref[name]
        assert set(r) <= set(d)
        for section, content in r.items():
            if isinstance(content, dict):
                assert {k: d[section][k] for k in content} == content, (name, section)
            else:
                assert d[section] == content, (name, section)


def test_nij_intercepts_from_the_table():
    assert injury.NIJ_THESIS == (4500.0, 4500.0, 310.0, 125.0)
    assert injury.NIJ_HYBRID_III_50M == (6806.0, 6160.0, 310.0, 135.0)
    assert injury.NKM_SCHMITT_2002 == (845.0, 845.0, 88.1, 47.5)
    text = (shipped_dir("data") / "nij_intercepts.csv").read_text()
    assert "FMVSS No. 208" in text and "Eppinger" in text and "Schmitt" in text  # citations


def test_registry_file_has_provenance_for_every_dataset():
    assert (shipped_dir("data") / "datasets.toml").is_file()
    assert set(D.DATASETS) == {"nbdl-frontal-15g", "stemper2004-rear", "kang2018-headneck",
                               "fsu-moment-angle"}
    for d in D.DATASETS.values():
        for k in ("title", "origin", "licence", "reference", "units", "frame", "caveats"):
            assert getattr(d, k).strip(), (d.name, k)
        assert d.files and all(len(f.sha256) == 64 for f in d.files)
        assert "@" in d.origin  # repository @ commit


def test_find_file_from_the_working_directory_its_parent_or_the_package(tmp_path, monkeypatch):
    from neckjax.core.resources import find_file

    (tmp_path / "studies").mkdir()
    own = tmp_path / "studies" / "rear_population.toml"
    own.write_text("# a user's copy\n")
    (tmp_path / "notebooks").mkdir()
    monkeypatch.chdir(tmp_path / "notebooks")  # a notebook runs in notebooks/
    assert find_file("studies/rear_population.toml") == own.resolve()
    monkeypatch.chdir(tmp_path / "studies")  # neither here nor one up: the shipped copy
    found = find_file("studies/rear_sensitivity.toml")
    assert found == (shipped_dir("studies") / "rear_sensitivity.toml").resolve()
    with pytest.raises(FileNotFoundError, match="studies/none.toml not found"):
        find_file("studies/none.toml")
