"""What the package ships: the product (adafit, pipelines, evaluation) and its one model, no studies and no runs."""

import tomllib

from setuptools import find_namespace_packages, find_packages

from adafit.data.root import PROJECT_ROOT


def test_the_package_ships_no_research_and_one_model():
    cfg = tomllib.loads((PROJECT_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    find = cfg["packages"]["find"]
    packages = find_packages(PROJECT_ROOT, include=find["include"], exclude=find["exclude"])
    assert {p.split(".")[0] for p in packages} == {"adafit", "pipelines", "evaluation"}
    assert not [p for p in packages if "studies" in p or "research" in p]
    # nothing under research/ would be picked up either way
    assert not [p for p in find_namespace_packages(PROJECT_ROOT, include=find["include"]) if p.startswith("research")]
    assert cfg["package-data"]["adafit"] == ["checkpoints/*.pt", "checkpoints/*.json"]
    assert sorted(p.name for p in (PROJECT_ROOT / "adafit" / "checkpoints").glob("*.pt")) == ["adafit-lite.pt"]
