"""MJPEG-over-HTTP codec: round trips in any chunking, clear errors on bad bytes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.camera import codec
from devices.camera.codec import CameraPart, CameraStreamError, StreamParser, StreamStart

jpeg_like = st.binary(min_size=0, max_size=300).map(lambda b: b"\xff\xd8" + b)
counters = st.integers(min_value=0, max_value=2**63)
stamps = st.floats(min_value=-1e10, max_value=1e10, allow_nan=False, allow_infinity=False)


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:], strict=False)]


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(st.tuples(jpeg_like, counters, stamps), min_size=1, max_size=5),
       cuts=st.lists(st.integers(min_value=0, max_value=10_000), max_size=30))
def test_round_trip_any_chunking(frames: list[tuple[bytes, int, float]], cuts: list[int]) -> None:
    wire = codec.encode_response_head() + b"".join(
        codec.encode_part(j, c, t) for j, c, t in frames)
    parser = StreamParser()
    items: list[StreamStart | CameraPart] = []
    for chunk in _chunks(wire, cuts):
        items += parser.feed(chunk)
    parser.finish()
    assert isinstance(items[0], StreamStart) and items[0].boundary == codec.BOUNDARY
    parts = items[1:]
    assert [(p.jpeg, p.frame_counter) for p in parts] == [(j, c) for j, c, _ in frames]
    for p, (_, _, t) in zip(parts, frames, strict=True):
        assert p.t_sample_s == pytest.approx(t, abs=1e-9, rel=1e-15)
        assert p.headers["content-type"] == "image/jpeg"
        assert int(p.headers["content-length"]) == len(p.jpeg)


@settings(max_examples=200, deadline=None)
@given(noise=st.binary(max_size=400), cuts=st.lists(st.integers(0, 500), max_size=10))
def test_random_bytes_only_raise_stream_errors(noise: bytes, cuts: list[int]) -> None:
    parser = StreamParser()
    for chunk in _chunks(noise, cuts):
        parser.push(chunk)
        for _ in range(len(noise) + 10):  # pop makes progress: bounded
            try:
                if parser.pop() is None:
                    break
            except CameraStreamError:
                continue
        else:
            pytest.fail("parser did not converge")
    # A valid part after the noise is still found.
    good = codec.encode_part(b"\xff\xd8ok", 7, 1.5)
    found: list[StreamStart | CameraPart] = []
    parser.push(b"\r\n" + good)
    for _ in range(len(noise) + len(good) + 10):
        try:
            item = parser.pop()
        except CameraStreamError:
            continue
        if item is None:
            break
        found.append(item)
    assert any(isinstance(i, CameraPart) and i.frame_counter == 7 for i in found)


def test_jpeg_round_trip() -> None:
    yy, xx = np.mgrid[0:40, 0:60]
    img = np.stack([xx * 4, yy * 6, (xx + yy) * 2], axis=-1).astype(np.uint8)
    out = codec.decode_jpeg(codec.encode_jpeg(img, 95))
    assert out.shape == img.shape
    assert np.abs(out.astype(int) - img).mean() < 3


@pytest.mark.parametrize(("wire", "field"), [
    (b"garbage\r\n\r\n", "expected boundary line '--hilframe'"),
    (b"--hilframe\r\nContent-Length: 12x\r\nX-Frame-Counter: 1\r\nX-Timestamp: 0\r\n\r\n",
     "Content-Length"),
    (b"--hilframe\r\nContent-Length: 2\r\nX-Timestamp: 0\r\n\r\n", "X-Frame-Counter is missing"),
    (b"--hilframe\r\nContent-Length: 2\r\nX-Frame-Counter: -3\r\nX-Timestamp: 0\r\n\r\n",
     "X-Frame-Counter"),
    (b"--hilframe\r\nContent-Length: 2\r\nX-Frame-Counter: 3\r\nX-Timestamp: soon\r\n\r\n",
     "X-Timestamp"),
    (b"--hilframe\r\nContent-Type: text/plain\r\nX-Frame-Counter: 3\r\nX-Timestamp: 1\r\n\r\n",
     "Content-Type"),
    (b"--hilframe\r\nno colon here\r\n\r\n", "not 'Name: value'"),
    (b"--hilframeX\r\n\r\n", "does not match boundary"),
    (b"HTTP/1.0 404 Not Found\r\nContent-Type: text/plain\r\n\r\n", "expected 200"),
    (b"HTTP/1.0 200 OK\r\nContent-Type: image/jpeg\r\n\r\n", "multipart/x-mixed-replace"),
    (b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\nContent-Type: "
     b"multipart/x-mixed-replace; boundary=a\r\n\r\n", "Transfer-Encoding"),
])
def test_bad_bytes_name_the_field(wire: bytes, field: str) -> None:
    with pytest.raises(CameraStreamError, match=field.replace("(", r"\(")):
        StreamParser().feed(wire)


def test_truncated_part_is_a_clear_error() -> None:
    part = codec.encode_part(b"\xff\xd8" + bytes(100), 5, 0.2)
    with pytest.raises(CameraStreamError, match=r"truncated.*expected 102 bytes of JPEG"):
        codec.decode_part(part[:-40])
    with pytest.raises(CameraStreamError, match="inside its boundary line or headers"):
        codec.decode_part(part[:60])
    parser = StreamParser()
    assert parser.feed(part[:-40]) == []
    with pytest.raises(CameraStreamError, match="X-Frame-Counter 5"):
        parser.finish()


def test_not_a_jpeg_is_a_clear_error() -> None:
    with pytest.raises(CameraStreamError, match="not a JPEG"):
        codec.decode_jpeg(b"PNG....")
    with pytest.raises(CameraStreamError, match="does not decode"):
        codec.decode_jpeg(b"\xff\xd8" + bytes(50))


def test_parts_without_content_length_end_at_the_next_boundary() -> None:
    wire = (b"--b\r\nX-Frame-Counter: 1\r\nX-Timestamp: 0.5\r\n\r\n\xff\xd8one\r\n"
            b"--b\r\nX-Frame-Counter: 2\r\nX-Timestamp: 0.6\r\n\r\n\xff\xd8two\r\n--b\r\n")
    parts = StreamParser("b").feed(wire)
    assert [(p.frame_counter, p.jpeg) for p in parts] == [(1, b"\xff\xd8one"), (2, b"\xff\xd8two")]


def test_boundary_comes_from_the_response_head() -> None:
    head = (b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace;boundary=\"--myb\"\r\n"
            b"\r\n")
    parser = StreamParser()
    items = parser.feed(head + codec.encode_part(b"\xff\xd8x", 9, 3.0, boundary="myb"))
    assert isinstance(items[0], StreamStart) and items[0].boundary == "myb"
    assert isinstance(items[1], CameraPart) and items[1].frame_counter == 9


def test_parser_resyncs_after_garbage() -> None:
    parser = StreamParser()
    good = codec.encode_part(b"\xff\xd8abc", 3, 1.0)
    with pytest.raises(CameraStreamError):
        parser.feed(b"junk junk\r\n" + good)
    assert [p.frame_counter for p in parser.feed(b"")] == [3]
    assert parser.skipped_bytes > 0


def test_encode_rejects_bad_fields() -> None:
    with pytest.raises(ValueError, match="frame_counter"):
        codec.encode_part(b"", -1, 0.0)
    with pytest.raises(ValueError, match="t_sample_s"):
        codec.encode_part(b"", 1, float("nan"))
