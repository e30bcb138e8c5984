"""The shared strict reader: one opener and one JSON reader for every input file."""

import json
import os
import socket

import pytest

from gazeshare.errors import InputError
from gazeshare._io import (
    TEMP_MARK,
    Checker,
    NonFinite,
    Range,
    check_input,
    parse_json,
    read_input_text,
    read_json,
)


def _one_line_naming(info, path):
    message = str(info.value)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(str(path).replace("\n", "\\n")), message
    return message


def test_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / "cues.jsonl"
    os.mkfifo(fifo)  # nobody writes: opening it for reading would block forever
    with pytest.raises(InputError, match="is a FIFO") as info:
        read_input_text(fifo, what="a cue log")
    _one_line_naming(info, fifo)


def test_device_behind_a_symlink_is_refused(tmp_path):
    link = tmp_path / "scene.json"
    link.symlink_to("/dev/zero")
    with pytest.raises(InputError, match="character device") as info:
        read_json(link)
    _one_line_naming(info, link)


def test_socket_and_folder_are_refused(tmp_path):
    sock_path = tmp_path / "s.json"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(sock_path))
        with pytest.raises(InputError, match="is a socket"):
            check_input(sock_path)
    with pytest.raises(InputError, match="is a folder"):
        check_input(tmp_path)


def test_symlink_loop_is_one_line(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.symlink_to(b)
    b.symlink_to(a)
    with pytest.raises(InputError, match="loop of symbolic links") as info:
        read_json(a)
    _one_line_naming(info, a)


def test_newline_in_a_file_name_stays_on_one_line(tmp_path):
    path = tmp_path / "bad\nname.json"
    path.write_bytes(b"{")
    with pytest.raises(InputError) as info:
        read_json(path)
    assert "bad\\nname.json" in _one_line_naming(info, path)


def test_size_is_capped_before_reading(tmp_path):
    path = tmp_path / "big.json"
    path.write_bytes(b" " * 2000)
    with pytest.raises(InputError, match="too large"):
        read_json(path, max_bytes=1000)


def test_temp_files_are_never_inputs(tmp_path):
    path = tmp_path / f".params.json.x1y2{TEMP_MARK}"
    path.write_text("{}")
    with pytest.raises(InputError, match="temporary file"):
        read_json(path)


def test_utf8_and_bom_uniform(tmp_path):
    path = tmp_path / "x.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps({"a": 1}).encode())
    assert read_json(path) == {"a": 1}
    path.write_bytes(b'{"a": "\xff"}')
    with pytest.raises(InputError, match=r"not UTF-8 text \(byte 0xff at offset 7, line 1\)"):
        read_json(path)
    path.write_bytes('{"a": 1}'.encode("utf-16"))
    with pytest.raises(InputError, match="looks like UTF-16"):
        read_json(path)


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000, "nested too deeply"),
    ('{"a": ' * 70 + "1" + "}" * 70, "nested too deeply"),
    ("[" + "1" * 5000 + "]", None),
    ('{"a": 1, "b": {"c": 2, "c": 3}}', "b.c: duplicate key"),
    ("{", "invalid JSON at line 1 column 2"),
    ("", "invalid JSON at line 1 column 1"),
])
def test_json_limits(text, message):
    if message is None:
        (value,) = parse_json(text, "f.json")
        assert isinstance(value, NonFinite) and "too large" in value.text
        return
    with pytest.raises(InputError, match=message) as info:
        parse_json(text, "f.json")
    assert str(info.value).startswith("f.json: ")


def test_non_finite_numbers_are_markers_the_checks_refuse():
    doc = parse_json('{"a": Infinity, "b": -Infinity, "c": NaN, "d": 1e999}', "f.json")
    assert [doc[k].value for k in "ab"] == [float("inf"), float("-inf")]
    check = Checker("f.json")
    for key in "abcd":
        with pytest.raises(InputError, match=f"f.json: {key}: must be a finite number"):
            check.number(doc[key], key)


@pytest.mark.parametrize("value, message", [
    (True, "must be a number, got true"),
    ("5", "must be a number, got a string"),
    (-1, "must be > 0, got -1"),
])
def test_typed_checks(value, message):
    with pytest.raises(InputError, match=f"f.json: rate_hz: {message}"):
        Checker("f.json").number(value, "rate_hz", Range(0.0, low_open=True))
