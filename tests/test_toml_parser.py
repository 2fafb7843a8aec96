"""The TOML parser of every input file (predsync.core.validation.parse_toml): tomli, compiled,
reading TOML 1.0 exactly as the standard library's tomllib."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize(
    "text",
    [
        "a = 1\nb = {x = 1,\n y = 2}\n",  # TOML 1.1: newlines in inline tables
        "x = {a = 1,}\n",  # TOML 1.1: a trailing comma
        's = "\\e"\n',  # TOML 1.1: the escape \e
        "d = 1979-05-27T07:32Z\n",  # TOML 1.1: a time without seconds
        "steps = \n",
        "a = [1, 2]\nb = 1e3\nc = inf\n[t]\nk = 'v'\n",
    ],
)
def test_the_toml_parser_is_the_standard_librarys(text):
    """Files are read by tomli (compiled); it accepts what tomllib accepts, no TOML 1.1."""
    import tomllib

    from predsync.core.errors import PredsyncError
    from predsync.core.validation import parse_toml

    try:
        expect = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        with pytest.raises(PredsyncError, match="malformed TOML") as got:
            parse_toml(text, "f.toml")
        assert str(got.value) == f"f.toml: malformed TOML: {exc}"
    else:
        assert parse_toml(text, "f.toml") == expect
