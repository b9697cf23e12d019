"""The TOML files the project writes (scenarios, agent and bridge configs, via tomli-w) read back
unchanged with tomllib, whatever their strings hold: control characters, quotes, backslashes,
newlines, unicode. The hand-written writer this replaced wrote \\x01 and \\x7f raw, which tomllib
rejects."""

from __future__ import annotations

import tomllib

import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from deploy.render import _toml

HOSTILE = ["\x01", "\x7f", "a\x00b", "\x1b[31mred\x1b[0m", '"', "'", '"""', "'''", "\\", "\\n",
           "line 1\nline 2", "cr\r\nlf", "tab\there", "ünïcødé", "日本語", "emoji \U0001F916",
           "\u2028\u2029", "\ufeffbom", "# not a comment", "key = value", "[table]", ""]


@pytest.mark.parametrize("s", HOSTILE)
def test_hostile_strings_round_trip_as_values_and_keys(s):
    data = {"name": s, "list": [s, s], "table": {s: s, "nested": {"k": s}},
            "rows": [{"id": 1, "note": s}], "inline": {"a": [s]}}
    text = tomli_w.dumps(data)
    assert tomllib.loads(text) == data
    assert tomllib.loads(_toml(data, header=s)) == data


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(), st.one_of(st.text(), st.lists(st.text(), max_size=3),
                                            st.dictionaries(st.text(), st.text(), max_size=3)),
                       max_size=5),
       st.text())
def test_any_text_round_trips(data, header):
    assert tomllib.loads(_toml(data, header=header)) == data


def test_floats_read_back_bit_for_bit():
    data = {"x": [0.1, 1e-300, 2.0 ** 0.5, -0.0, 1.7976931348623157e308]}
    assert tomllib.loads(tomli_w.dumps(data)) == data
