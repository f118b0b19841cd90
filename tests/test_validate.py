"""``votabench.validate``: pydantic models checked into one line that names the option."""

from __future__ import annotations

from typing import Literal

import pytest
from pydantic import BaseModel, Field

from votabench.validate import validated


class _Opts(BaseModel):
    n: int = Field(1, ge=1)
    rate: float = 0.5
    flag: bool = False
    mode: Literal["a", "b"] = "a"


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"n": 0}, "n must be at least 1, got 0"),
        ({"n": "x"}, "n must be an integer, got 'x'"),
        ({"rate": "fast"}, "rate must be a number, got 'fast'"),
        ({"flag": "maybe"}, "flag must be true or false, got 'maybe'"),
        ({"mode": "c"}, "mode must be 'a' or 'b', got 'c'"),
    ],
)
def test_a_bad_value_is_one_line_naming_it(values, message):
    with pytest.raises(KeyError) as e:
        validated(_Opts, KeyError, "opts: ", **values)
    assert e.value.args[0] == f"opts: {message}"


def test_strings_from_the_command_line_are_converted():
    assert validated(_Opts, ValueError, n="3", rate="0.25", flag="true") == _Opts(n=3, rate=0.25, flag=True)
