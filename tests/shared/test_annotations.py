"""Annotation parsing: every malformed document is a UserError that says where."""

from __future__ import annotations

import pytest

from shared.errors import UserError
from shared.schemas.annotations import parse_annotations

GOOD = {
    "blank": "TRK-A",
    "corners": {"O": [10, 20], "P": [300, 22], "R": [301, 100], "Q": [9, 98]},
    "curves": {"upper": [[20, 60], [100, 61]], "lower": [[20, 80], [100, 82]]},
}


def test_good_document():
    a = parse_annotations(GOOD)
    assert a.corners.P == (300.0, 22.0) and len(a.curves.upper) == 2


def test_only_blank_is_accepted_for_automatic_modes():
    assert parse_annotations('{"blank": "KW1"}').corners is None


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"blank": "TRK-A", "corners": {"O": [1, 2],}}', "malformed JSON at line 1, column"),
        ('{"blank": "TRK-A",\n "corners": ', "line 2"),
        ('"just a string"', "expected a JSON object"),
        ('{"corners": {}}', "blank"),
        ('{"blank": "A", "corners": {"O": [1]}}', "corners.O"),
        ('{"blank": "A", "corners": {"X": [1, 2]}}', "corners.X"),
        ('{"blank": "A", "curves": {"upper": [[1, "a"]]}}', "curves.upper.0.1"),
        ('{"blank": "A", "corners": {"O": [NaN, 1]}}', "finite"),
    ],
)
def test_malformed(text, needle):
    with pytest.raises(UserError, match=needle.replace(".", r"\.")):
        parse_annotations(text)


def test_not_utf8():
    with pytest.raises(UserError, match="not UTF-8"):
        parse_annotations(b"\xff\xfe{")
