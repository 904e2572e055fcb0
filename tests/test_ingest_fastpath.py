"""The vectorised readers of the line engine agree line for line with its per-line classifier: the
same samples (values to the bit), the same rejects with the same reasons, on any text."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from allanflow.ingest.lines import (
    HOST_STAMP,
    Layout,
    LineStore,
    host_seconds,
    parse_lines,
    parse_table,
    single_delimiter_layout,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import classified_one_by_one

AXES6 = ["ax", "ay", "az", "gx", "gy", "gz"]
I2CDEVLIB = Layout(AXES6, {a: (a, 0.5) for a in AXES6}, None, prefix="a/g:")
NUMBERS = Layout(["t", *AXES6], {"t": ("t", 1e-3)} | {a: (a, 0.5) for a in AXES6}, None, time_unit_s=1e-3)


def i2cdevlib_rows(n: int, separator: str = "\t") -> list[str]:
    return [separator.join(["a/g:", str(i), "-4", "16384", "0", "1", "-131"]) for i in range(n)]


def numbers_rows(n: int, separator: str = " ") -> list[str]:
    return [separator.join([str(1000 + 10 * i), str(i), "0", "16384", "-1.5e2", "+.5", "7."]) for i in range(n)]


def token_soup(rows: list[str]) -> st.SearchStrategy:
    """Lines near the real ones: edited rows, tokens of numbers and separators, and arbitrary text."""
    pieces = st.sampled_from(["a/g:", "\t", " ", ",", "  ", "1", "-2", "3.5", "1e3", "nan", "inf", "+", ".", "1,5", ""])
    return st.one_of(
        st.sampled_from(rows),
        st.lists(pieces, max_size=14).map("".join),
        st.text(alphabet=st.characters(min_codepoint=0, max_codepoint=0x2FF), max_size=40),
        st.tuples(st.sampled_from(rows), st.sampled_from(["", " ", "\t", ",", " x", "\t1"])).map("".join),
    )


def agree(layout: Layout, head: list[str], body: list[str]) -> None:
    store = LineStore("\n".join([*head, *body]).encode("utf-8", errors="surrogatepass"))
    fast, slow = parse_table(store, 0, layout), parse_lines(store, range(len(store)), layout)
    assert fast.lines.tolist() == slow.lines.tolist()
    assert [(r[0], r[1]) for r in fast.rejects] == [(r[0], r[1]) for r in slow.rejects]
    assert (fast.recognised, fast.resets) == (slow.recognised, slow.resets)
    for q in slow.cols:
        assert np.array_equal(np.asarray(fast.cols[q]), slow.cols[q])


@settings(max_examples=150, deadline=None)
@given(body=st.lists(token_soup(i2cdevlib_rows(4)), max_size=60), separator=st.sampled_from(["\t", " ", ","]))
def test_i2cdevlib_lines_read_vectorised_as_one_by_one(body, separator):
    agree(I2CDEVLIB, i2cdevlib_rows(3, separator), body)


@settings(max_examples=150, deadline=None)
@given(body=st.lists(token_soup(numbers_rows(4)), max_size=60), separator=st.sampled_from([" ", "\t", ","]))
def test_rows_of_numbers_read_vectorised_as_one_by_one(body, separator):
    agree(NUMBERS, numbers_rows(3, separator), body)


@settings(max_examples=150, deadline=None)
@given(
    body=st.lists(token_soup(numbers_rows(2)), max_size=60),
    layout=st.sampled_from([NUMBERS, I2CDEVLIB, replace(NUMBERS, header=numbers_rows(1)[0])]),  # its repeats: resets
    duplicates=st.booleans(),
    block=st.sampled_from([1, 3, 1 << 16]),
)
def test_the_classifier_judges_each_distinct_line_as_line_by_line(body, layout, duplicates, block):
    store = LineStore("\n".join([*numbers_rows(2), *body, *numbers_rows(2)]).encode("utf-8", errors="surrogatepass"))
    rows = range(1, len(store))
    with pytest.MonkeyPatch.context() as patch:  # small blocks and a small verdict cache: repeats past both
        patch.setattr("allanflow.ingest.lines.LOOKUP_LINES", block)
        patch.setattr("allanflow.ingest.lines.KNOWN_VERDICTS", 2)
        parsed = parse_lines(store, rows, layout, duplicates)
    lines, values, rejects, recognised, resets = classified_one_by_one(store, rows, layout, duplicates)
    assert parsed.lines.tolist() == lines
    assert list(parsed.rejects) == rejects
    assert (parsed.recognised, parsed.resets) == (recognised, resets)
    for q in layout.quantities:
        assert parsed.cols[q].tolist() == [v[q] for v in values]


def test_a_clean_prefixed_log_takes_the_vectorised_reader():
    store = LineStore("\n".join(i2cdevlib_rows(5)).encode())
    single = single_delimiter_layout(store, 0, I2CDEVLIB)
    assert single is not None and single.delimiter == "\t" and single.literal == "a/g:"


def test_a_first_line_of_mixed_separators_is_read_line_by_line():
    store = LineStore(b"1000 1,0 16384 0 0 0\n")
    assert single_delimiter_layout(store, 0, NUMBERS) is None
    assert parse_table(store, 0, NUMBERS).lines.tolist() == [1]


NAMED_TAB = Layout(["name", "ax", "ay"], {"ax": ("ax", 1.0), "ay": ("ay", 1.0)}, "\t")
TAB_NAMED_LAST = Layout(["ax", "ay", "name"], {"ax": ("ax", 1.0), "ay": ("ay", 1.0)}, "\t")


@settings(max_examples=150, deadline=None)
@given(
    body=st.lists(
        st.one_of(
            token_soup(["x\t1\t2", "\t3\t4", "y\t5\t "]),
            st.tuples(st.sampled_from(["", " ", "\t", " \t"]), st.sampled_from(["x\t1\t2", "1\t2\tx"])).map("".join),
        ),
        max_size=40,
    ),
    layout=st.sampled_from([NAMED_TAB, TAB_NAMED_LAST]),
)
def test_a_column_of_text_at_either_end_of_a_tab_separated_line_reads_as_one_by_one(body, layout):
    """The classifier strips a line before it splits it: where the delimiter is whitespace, an empty
    first field or a last field of spaces is lost there, in a column polars reads as text or not at all."""
    agree(layout, ["x\t1\t2" if layout is NAMED_TAB else "1\t2\tx"], body)


def test_a_field_of_text_in_a_layout_split_on_any_separator_is_read_line_by_line():
    """A line split on any run of whitespace or commas: a field that is not a quantity may hold a comma
    (one more field to the classifier) or be empty, which polars, splitting on one character, cannot tell."""
    layout = Layout(["t", "ax", "name"], {"t": ("t", 1e-3), "ax": ("ax", 1.0)}, None, time_unit_s=1e-3)
    agree(layout, ["1 2 x"], ["2 3 y,5", "3 4  ", "4 5 z"])


MPU_HEADER = "sample,time_ms,dt_ms,ax_raw,ay_raw,az_raw,temp_raw,gx_raw,gy_raw,gz_raw"
MPU_NAMES = MPU_HEADER.split(",")
STAMPED_CSV = Layout(
    MPU_NAMES,
    {n: (n.replace("_raw", "").replace("time_ms", "t").replace("temp", "temp_c"), 0.5) for n in MPU_NAMES[1:]},
    ",",
    time_unit_s=1e-3,
    header=MPU_HEADER,
    host_time=True,
)
STAMPED_NUMBERS = Layout(AXES6, {a: (a, 0.5) for a in AXES6}, None, host_time=True)


def stamped(rows: list[str], iso: bool) -> list[str]:
    stamp = "2024-03-18T23:59:{:06.3f} -> " if iso else "23:59:{:06.3f} -> "
    return [stamp.format(50 + 0.25 * i) + row for i, row in enumerate(rows)]


def stamp_soup(rows: list[str]) -> st.SearchStrategy:
    stamps = st.sampled_from(
        [
            "10:00:00.000 -> ",
            "[10:00:01.5] ",
            "10:00:02\t",
            "2024-02-30T10:00:00 -> ",
            "2024-03-18 10:00:00.123456 | ",
            "10:00:00.1234567 ",
            "2024-03-18T10:00:00Z -> ",
            "",
        ]
    )
    return st.one_of(token_soup(rows), st.tuples(stamps, token_soup(rows)).map("".join))


@settings(max_examples=150, deadline=None)
@given(
    body=st.lists(stamp_soup([f"{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i in range(4)]), max_size=60),
    iso=st.booleans(),
)
def test_host_stamped_csv_lines_read_vectorised_as_one_by_one(body, iso):
    agree(STAMPED_CSV, stamped([f"{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i in range(3)], iso), body)


@settings(max_examples=150, deadline=None)
@given(body=st.lists(stamp_soup([" ".join(["1", "-4", "16384", "0", "1", "-131"])]), max_size=60), iso=st.booleans())
def test_host_stamped_numbers_read_vectorised_as_one_by_one(body, iso):
    agree(STAMPED_NUMBERS, stamped(["1 -4 16384 0 1 -131"] * 3, iso), body)


def test_host_stamped_lines_take_the_vectorised_reader(monkeypatch):
    store = LineStore("\n".join(stamped(["1 -4 16384 0 1 -131"] * 5, iso=False)).encode())
    monkeypatch.setattr("allanflow.ingest.lines.classify", None)  # any line by line reading would fail
    parsed = parse_table(store, 0, STAMPED_NUMBERS)
    assert parsed.lines.tolist() == [1, 2, 3, 4, 5]
    assert np.asarray(parsed.cols["host_t"]).tolist() == [86_390.0 + 0.25 * i for i in range(5)]


def test_a_line_starting_with_a_hash_is_a_comment_whatever_its_fields():
    layout = Layout(MPU_NAMES, STAMPED_CSV.roles, ",", time_unit_s=1e-3, header=MPU_HEADER)
    body = ["#,10,10,1,-3,16384,-1000,1,2,131", " #x,20,10,1,-3,16384,-1000,1,2,131"]
    agree(layout, ["0,0,10,0,-3,16384,-1000,1,2,131"], body)
    agree(STAMPED_CSV, stamped(["0,0,10,0,-3,16384,-1000,1,2,131", *body], iso=False), [])


def test_host_stamps_glued_to_the_first_field_are_read_in_one_go(monkeypatch):
    rows = stamped([f"{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i in range(5)], iso=True)
    monkeypatch.setattr("allanflow.ingest.lines.classify", None)  # any line by line reading would fail
    parsed = parse_table(LineStore("\n".join(rows).encode()), 0, STAMPED_CSV)
    assert parsed.lines.tolist() == [1, 2, 3, 4, 5]
    assert np.asarray(parsed.cols["host_t"]).tolist() == [1710806390.0 + 0.25 * i for i in range(5)]


STAMP_SHAPES = st.tuples(
    st.sampled_from(["", "["]),
    st.integers(0, 6),  # digits of the fraction
    st.sampled_from([" -> ", ">", " | ", ";", "\t", " ", "  ->  "]),
)


@settings(max_examples=100, deadline=None)
@given(
    shape=STAMP_SHAPES,
    stamps=st.lists(
        st.tuples(st.integers(0, 99), st.integers(0, 99), st.integers(0, 10**6 - 1)), min_size=1, max_size=20
    ),
)
def test_stamps_of_the_first_lines_shape_are_read_from_its_bytes(shape, stamps):
    """Every line of the first line's stamp shape is read without regular expressions, to the seconds
    host_seconds gives (any two digits are taken as hours, minutes, seconds, as it takes them)."""
    bracket, places, separator = shape
    texts = []
    for hours, minutes, micros in stamps:
        seconds = f"{micros // 10**4:02d}" + (f".{micros % 10**places:0{places}d}" if places else "")
        texts.append(f"{bracket}{hours:02d}:{minutes:02d}:{seconds}{']' if bracket else ''}{separator}")
    rows = [text + f"{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i, text in enumerate(texts)]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("allanflow.ingest.lines.classify", None)  # any line by line reading would fail
        patch.setattr("allanflow.ingest.lines._unstamped", None)  # and any regular expression
        parsed = parse_table(LineStore("\n".join(rows).encode()), 0, STAMPED_CSV)
    expected = [host_seconds(HOST_STAMP.match(text).group("stamp")) for text in texts]
    assert parsed.lines.tolist() == list(range(1, len(rows) + 1))
    assert np.asarray(parsed.cols["host_t"]).tolist() == expected


def test_stamps_of_other_shapes_than_the_first_lines_are_read_vectorised_too(monkeypatch):
    texts = ["10:00:00.000 -> ", "10:00:00.01 -> ", "[10:00:00.020] ", "10:00:00.030 ->  ", "10:00:00.040 -> "]
    rows = [text + f"{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i, text in enumerate(texts)]
    monkeypatch.setattr("allanflow.ingest.lines.classify", None)
    parsed = parse_table(LineStore("\n".join(rows).encode()), 0, STAMPED_CSV)
    assert parsed.lines.tolist() == [1, 2, 3, 4, 5]
    assert np.asarray(parsed.cols["host_t"]).tolist() == [36_000.0, 36_000.01, 36_000.02, 36_000.03, 36_000.04]


ROW = "0,0,10,0,-3,16384,-1000,1,2,131"


@pytest.mark.parametrize("first", ["10:00:00.000 ", "10:00:00.000\t", "10:00:00.000 -> ", "[10:00:00.000] "])
@pytest.mark.parametrize(
    "after", [">#", "|#", ";#", "->#", "> #", ",", " ,", "\t,", "\x1c#", "-5", "#", "", "5 ", "\x1c5"]
)
def test_what_follows_a_stamp_of_the_first_lines_shape_is_judged_as_one_by_one(first, after):
    """Bytes after a stamp of the first line's shape that the classifier's HOST_STAMP takes into the
    separator (another separator after spaces, the delimiter), or strips (\\x1c-\\x1f as str.strip)."""
    agree(STAMPED_CSV, [first + ROW, "10:00:00.010" + first[12:] + after + ROW[1:], first + ROW], [])


@pytest.mark.parametrize("text", ["10:00:00.000 -> ", "10:00:00.000 ->", "10:00:00.000 -> \n10:00:00.010 -> 1"])
def test_a_piece_of_stamps_without_bodies_is_judged_as_one_by_one(text):
    agree(STAMPED_CSV, [text], [])


def test_a_first_stamp_with_a_run_of_spaces_is_read_as_one_by_one():
    rows = [f"10:00:00.{i:03d} ->{' ' * 2000}{i},{10 * i},10,{i},-3,16384,-1000,1,2,131" for i in range(50)]
    agree(STAMPED_CSV, rows, [])


def spiked_rows(n: int, spikes: list[tuple[int, int, int]]) -> list[int]:
    """Millisecond stamps every 10 ms from 1000, with runs of ``(where, how many, by)`` bad stamps."""
    stamps = [1000 + 10 * i for i in range(n)]
    for where, run, by in spikes:
        for k in range(where, min(where + run, n)):
            stamps[k] = max(0, stamps[k] + by)
    return stamps


SPIKES = st.lists(
    st.tuples(
        st.one_of(st.integers(0, 2), st.integers(0, 59), st.integers(57, 59)),  # start, anywhere, end
        st.integers(1, 5),
        st.sampled_from([99_999_000, 2_000_000, -900, -5_000, 400]),  # ahead or behind, far or near
    ),
    max_size=3,
)


@settings(max_examples=60, deadline=None)
@given(spikes=SPIKES, shape=st.sampled_from(["numbers", "mpu6050-serial"]))
def test_isolated_bad_stamps_are_judged_alike_vectorised_and_line_by_line(tmp_path_factory, spikes, shape):
    """Spikes ahead and behind, single and a few in a row, at the start, middle and end: the stage reads
    the same samples (to the bit) and the same rejects through the vectorised reader as line by line."""
    import pytest
    from allanflow.ingest import raw_logs

    stamps = spiked_rows(60, spikes)
    if shape == "numbers":
        text = "\n".join(f"{t} {i} 0 16384 -1.5e2 +.5 7." for i, t in enumerate(stamps))
    else:
        text = "\n".join([MPU_HEADER, *(f"{i},{t},10,{i},-3,16384,-1000,1,2,131" for i, t in enumerate(stamps))])
    path = tmp_path_factory.mktemp("spikes") / "s.log"
    path.write_text(text + "\n")
    sensor = {"format": "mpu6050-serial", "accel_range_g": 2, "gyro_range_dps": 250}

    def read():
        try:
            result = raw_logs.ingest(path, sensor)
        except raw_logs.IngestError as err:
            return str(err)
        return result.samples, result.rejects, result.meta["discontinuities"]

    fast = read()
    with pytest.MonkeyPatch.context() as patch:

        def one_by_one(store, first, layout):
            return parse_lines(store, range(first, len(store)), layout)

        patch.setattr(raw_logs, "parse_table", one_by_one)
        slow = read()
    if isinstance(fast, str):
        assert fast == slow
        return
    assert fast[0].equals(slow[0]) and fast[1:] == slow[1:]
