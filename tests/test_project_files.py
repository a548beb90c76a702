"""The files that say what the project is agree with each other: the licence, the citation file and
pyproject.toml, which pip and GitHub read."""

import tomllib
from pathlib import Path

import yaml

import mdcsan

ROOT = Path(__file__).resolve().parents[1]


def test_license_and_citation_agree_with_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert project["license"] == {"text": "MIT"}
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License\n\nCopyright (c) ")
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert citation["cff-version"] == "1.2.0" and citation["license"] == "MIT"
    assert citation["version"] == project["version"] == mdcsan.__version__
    papers = {r["title"]: r["year"] for r in citation["references"]}
    assert papers == {
        "Multi-Scale Dynamic Coding Improved Spiking Actor Network for Reinforcement Learning": 2022,
        "Deep Reinforcement Learning with Population-Coded Spiking Neural Network for Continuous Control": 2020,
        "Fully Spiking Actor Network With Intra-Layer Connections for Reinforcement Learning": 2024,
    }
    assert all(r["authors"] for r in citation["references"])
