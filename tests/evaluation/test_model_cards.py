"""The model cards the normals table writes: figures per split, rewritten only when they change."""

import json

from evaluation.adafit_table import update_cards


class _Table:
    """The part of a split's result table that a card reads: per-column RMS errors of each row."""

    def __init__(self, values: dict):
        self.columns = list(values)
        self._values = values

    def value(self, model, column):
        return self._values[column]

    def average(self, model):
        return sum(self._values.values()) / len(self._values)


def _card(path, benchmark):
    path.write_text(json.dumps({"name": "m", "parameters": 7, "benchmark": benchmark}, indent=1))


def test_a_card_keeps_what_this_run_did_not_change(tmp_path):
    card = tmp_path / "m.json"
    _card(card, {"source": "results/adafit.md", "test": {"none": 4.0, "low": 6.0, "mean": 5.0},
                 "val": {"none": 1.0, "low": 3.0, "mean": 2.0}})
    before = card.read_text()
    update_cards(["m"], {"test": _Table({"none": 4.0, "low": 6.0})}, "results/other.md", card_dir=tmp_path)
    assert card.read_text() == before  # the same figures from another table: the card is not touched
    update_cards(["m"], {"test": _Table({"none": 4.5, "low": 6.0})}, "results/other.md", card_dir=tmp_path)
    got = json.loads(card.read_text())
    assert got["benchmark"] == {"source": "results/other.md", "test": {"none": 4.5, "low": 6.0, "mean": 5.25},
                                "val": {"none": 1.0, "low": 3.0, "mean": 2.0}}  # val not scored: kept
    assert got["parameters"] == 7
    update_cards(["absent", str(tmp_path / "x.pt")], {"test": _Table({"none": 1.0})}, "r.md", card_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]  # no card: nothing written
