"""XDF reader on small XDF files written here byte by byte (the format's chunks:
file header, stream headers, samples, clock offsets, footers)."""

import struct

import numpy as np
import pytest

from gazeshare.importers import align_streams, detect_format, read_recordings, read_xdf
from gazeshare.errors import InputError


def _chunk(tag, content):
    body = struct.pack("<H", tag) + content
    return struct.pack("<BI", 4, len(body)) + body


def _stream_xml(name, type_, labels, rate, fmt="double64"):
    chans = "".join(f"<channel><label>{lb}</label><unit>degrees</unit></channel>" for lb in labels)
    return (
        f'<?xml version="1.0"?><info><name>{name}</name><type>{type_}</type>'
        f"<channel_count>{len(labels)}</channel_count><nominal_srate>{rate}</nominal_srate>"
        f"<channel_format>{fmt}</channel_format><source_id>{name}-1</source_id><version>1.1</version>"
        f"<created_at>0</created_at><uid>{name}-uid</uid><session_id>default</session_id>"
        f"<hostname>test</hostname><desc><channels>{chans}</channels></desc></info>"
    ).encode()


def write_xdf(path, streams):
    """streams: list of dicts name, type, labels, rate, time_s (device clock), data (n, c)
    (numbers; or strings: a one-channel string stream, e.g. markers), clock_offset_s (added
    by the recorder to reach its own clock)."""
    out = [b"XDF:", _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')]
    for sid, s in enumerate(streams, 1):
        out.append(
            _chunk(
                2,
                struct.pack("<I", sid) + _stream_xml(s["name"], s["type"], s["labels"], s["rate"],
                                                     "string" if _strings(s) else "double64"),
            )
        )
    for sid, s in enumerate(streams, 1):
        t = np.asarray(s["time_s"], float)
        if _strings(s):  # one varlen string per sample: length size 1, length, bytes
            x = [str(v).encode() for v in s["data"]]
            value = lambda i: b"\x01" + struct.pack("<B", len(x[i])) + x[i]  # noqa: E731
        else:
            x = np.asarray(s["data"], float)
            value = lambda i: x[i].astype("<f8").tobytes()  # noqa: E731
        for lo in range(0, len(t), 200):  # several sample chunks per stream
            rows = b"".join(
                b"\x08" + struct.pack("<d", t[i]) + value(i)
                for i in range(lo, min(lo + 200, len(t)))
            )
            n = min(200, len(t) - lo)
            out.append(_chunk(3, struct.pack("<I", sid) + struct.pack("<BI", 4, n) + rows))
        for tc in np.linspace(t[0], t[-1], 5) if len(t) else []:
            out.append(_chunk(4, struct.pack("<Idd", sid, tc, s.get("clock_offset_s", 0.0))))
    for sid, s in enumerate(streams, 1):
        t = np.asarray(s["time_s"], float)
        footer = (
            f'<?xml version="1.0"?><info><first_timestamp>{t[0] if len(t) else 0}</first_timestamp>'
            f"<last_timestamp>{t[-1] if len(t) else 0}</last_timestamp><sample_count>{len(t)}</sample_count></info>"
        ).encode()
        out.append(_chunk(6, struct.pack("<I", sid) + footer))
    path.write_bytes(b"".join(out))
    return path


def _strings(stream):
    return len(stream["data"]) > 0 and isinstance(stream["data"][0], str)


def _signals(seed=0, seconds=20.0):
    rng = np.random.default_rng(seed)
    te = np.arange(0, seconds, 1 / 250)
    th = np.arange(0, seconds, 1 / 200) + 0.0021
    f = rng.uniform(0.2, 1.2, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)

    def head(t):
        return sum(12 * np.sin(2 * np.pi * fi * t + p) for fi, p in zip(f, ph))

    eye = -head(te) + 0.2 * rng.standard_normal(len(te))  # the VOR holds gaze still
    return te, eye, th, head(th)


def test_xdf_eye_and_head_with_clock_offset(tmp_path):
    te, eye, th, head = _signals()
    offset = 0.25  # the head device's clock runs 0.25 s behind the recorder
    path = write_xdf(
        tmp_path / "rec.xdf",
        [
            {
                "name": "PupilGaze",
                "type": "Gaze",
                "labels": ["eye_yaw_deg", "eye_pitch_deg"],
                "rate": 250,
                "time_s": te + 100,
                "data": np.c_[eye, np.zeros_like(eye)],
            },
            {
                "name": "HeadIMU",
                "type": "Orientation",
                "labels": ["yaw", "pitch", "roll"],
                "rate": 200,
                "time_s": th + 100 - offset,
                "data": np.c_[head, np.zeros((len(th), 2))],
                "clock_offset_s": offset,
            },
        ],
    )
    assert detect_format(path) == ("xdf", "file")
    rec = read_xdf(path)
    eye_s, head_s = rec.streams
    assert (eye_s.name, head_s.name) == ("eye", "head")
    np.testing.assert_allclose(eye_s.angles["eye_yaw_deg"], eye)
    np.testing.assert_allclose(head_s.angles["head_yaw_deg"], head)
    # pyxdf applied the clock offsets: the streams are on one clock again
    _, alignment = align_streams(rec)
    assert abs(alignment.residual_lag_s) < 0.004 and alignment.residual_correlation > 0.9


def test_xdf_streams_picked_by_name_and_channel_map(tmp_path):
    te, eye, th, head = _signals(1, 5.0)
    path = write_xdf(
        tmp_path / "rec.xdf",
        [
            {
                "name": "Other",
                "type": "Markers",
                "labels": ["x"],
                "rate": 10,
                "time_s": np.arange(5.0),
                "data": np.zeros((5, 1)),
            },
            {
                "name": "Tracker2",
                "type": "ET",
                "labels": ["azimuth", "elevation"],
                "rate": 250,
                "time_s": te,
                "data": np.c_[-eye, np.ones_like(eye)],
            },
            {
                "name": "Rig",
                "type": "Mocap",
                "labels": ["hy", "hp"],
                "rate": 200,
                "time_s": th,
                "data": np.c_[-head, np.zeros_like(head)],
            },
        ],
    )
    with pytest.raises(InputError, match="no eye stream"):
        read_xdf(path)
    rec = read_xdf(
        path,
        eye_stream="tracker2",
        head_stream="Rig",
        channel_map={"head_yaw_deg": "-hy", "head_pitch_deg": "hp"},
    )
    np.testing.assert_allclose(rec.streams[0].angles["eye_yaw_deg"], eye)  # Pupil azimuth flipped
    np.testing.assert_allclose(rec.streams[1].angles["head_yaw_deg"], head)
    with pytest.raises(InputError, match="no channel 'nope'"):
        read_xdf(
            path, eye_stream="tracker2", head_stream="Rig", channel_map={"head_yaw_deg": "nope"}
        )


def test_xdf_bad_input(tmp_path):
    bad = tmp_path / "bad.xdf"
    bad.write_bytes(b"not an xdf file")
    with pytest.raises(InputError, match="not an XDF file"):
        read_xdf(bad)
    te = np.arange(0, 1, 1 / 250)
    empty = write_xdf(
        tmp_path / "empty.xdf",
        [
            {
                "name": "Gaze",
                "type": "Gaze",
                "labels": ["eye_yaw_deg"],
                "rate": 250,
                "time_s": np.zeros(0),
                "data": np.zeros((0, 1)),
            },
        ],
    )
    with pytest.raises(InputError, match="has no samples"):
        read_xdf(empty)
    radians = write_xdf(
        tmp_path / "rad.xdf",
        [
            {
                "name": "Gaze",
                "type": "Gaze",
                "labels": ["eye_yaw_deg"],
                "rate": 250,
                "time_s": te,
                "data": 0.5 * np.sin(2 * np.pi * te)[:, None],
            },
        ],
    )
    with pytest.raises(InputError, match="'eye_yaw_deg' looks like radians"):
        read_xdf(radians)
    cut = tmp_path / "cut.xdf"
    good = write_xdf(
        tmp_path / "good.xdf",
        [
            {
                "name": "Gaze",
                "type": "Gaze",
                "labels": ["eye_yaw_deg"],
                "rate": 250,
                "time_s": te,
                "data": 20 * np.sin(2 * np.pi * te)[:, None],
            },
        ],
    )
    cut.write_bytes(good.read_bytes()[:-300])
    # a cut file either still yields its complete chunks or is refused with one line
    try:
        rec = read_xdf(cut)
        assert len(rec.streams[0].time_s) <= 250
    except InputError as exc:
        assert str(cut) in str(exc) and "\n" not in str(exc)


def _gaze(te, **kw):
    return dict({"name": "Gaze", "type": "Gaze", "labels": ["eye_yaw_deg", "eye_pitch_deg"],
                 "rate": 250, "time_s": te,
                 "data": np.c_[20 * np.sin(2 * np.pi * te), 5 * np.cos(2 * np.pi * te)]}, **kw)


def _refused(path, message):
    with pytest.raises(InputError, match=message) as info:
        read_xdf(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_xdf_clocks_rates_and_values_that_lie(tmp_path):
    """A clock that goes back (also once pyxdf has fitted a line through it), a rate that
    is no sampling rate, a format XDF does not have, an infinite or overflowing angle, a
    second header of one stream, samples of a stream without a header, and channel labels
    that differ only in case: each one line, never a recording."""
    te = np.arange(0, 6, 1 / 250)
    back = te.copy()
    back[700:] -= 2.0
    _refused(write_xdf(tmp_path / "back.xdf", [_gaze(back)]),
             r"stream 'Gaze': 1500 samples in .* beyond its nominal 250 Hz: its clock went back")
    _refused(write_xdf(tmp_path / "rev.xdf", [_gaze(te[::-1].copy())]),
             r"stream 'Gaze': the timestamps go backwards at sample 2")
    for rate in (-250, "1e12", "nan", ""):
        _refused(write_xdf(tmp_path / "rate.xdf", [_gaze(te, rate=rate)]),
                 r"stream 1: nominal_srate '.*' is not a sampling rate")
    data = _gaze(te)["data"]
    for value, message in ((np.inf, "value 301 is inf"), (1e300, "an angle beyond")):
        bad = data.copy()
        bad[300, 0] = value
        _refused(write_xdf(tmp_path / "val.xdf", [_gaze(te, data=bad)]),
                 f"channel 'eye_yaw_deg': {message}")
    _refused(write_xdf(tmp_path / "case.xdf", [_gaze(te, labels=["eye_yaw_deg", "EYE_YAW_DEG"])]),
             r"stream 1: channel 'eye_yaw_deg' appears more than once")
    good = write_xdf(tmp_path / "good.xdf", [_gaze(te)]).read_bytes()
    f64 = tmp_path / "f64.xdf"
    f64.write_bytes(good.replace(b"<channel_format>double64<", b"<channel_format>float64<"))
    _refused(f64, r"stream 1: channel_format 'float64' is not an XDF format")
    header = _chunk(2, struct.pack("<I", 1) + _stream_xml("Gaze", "Gaze", ["eye_yaw_deg",
                                                                           "eye_pitch_deg"], 250))
    twice = tmp_path / "twice.xdf"
    twice.write_bytes(good.replace(header, header + header, 1))
    _refused(twice, r"a second header of stream 1")
    orphan = tmp_path / "orphan.xdf"
    samples = _chunk(3, struct.pack("<I", 9) + struct.pack("<BI", 4, 1) + b"\x08"
                     + struct.pack("<d", 0.0) + np.zeros(2).astype("<f8").tobytes())
    orphan.write_bytes(good + samples)
    _refused(orphan, r"samples of stream 9, which has no header")
    assert len(read_xdf(tmp_path / "good.xdf").streams[0].time_s) == len(te)


def test_read_recordings_on_xdf(tmp_path):
    te, eye, th, head = _signals(2, 10.0)
    # add gaze shifts: steps of the eye (with the head following a little later)
    step = np.where((te % 2.0) > 1.0, 20.0, 0.0)
    steph = np.where(((th - 0.1) % 2.0) > 1.0, 10.0, 0.0)
    path = write_xdf(
        tmp_path / "shifts.xdf",
        [
            {
                "name": "Gaze",
                "type": "Gaze",
                "labels": ["eye_yaw_deg", "eye_pitch_deg"],
                "rate": 250,
                "time_s": te,
                "data": np.c_[step + 0.05 * eye, np.zeros_like(te)],
            },
            {
                "name": "Head",
                "type": "Head",
                "labels": ["head_yaw_deg", "head_pitch_deg"],
                "rate": 200,
                "time_s": th,
                "data": np.c_[steph, np.zeros_like(th)],
            },
        ],
    )
    rec, end, info = read_recordings([path])
    assert len(end) >= 8
    assert info["head_reference"] == "world" and not info["torso_measured"]
    assert "torso_yaw_deg" not in rec.columns
