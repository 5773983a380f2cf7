"""The protocol description (host/protocol.json) is the one source of the wire layout: the
committed C header is what it gives, a change to it reaches the firmware's C core, the SIL
emulator and the host codec together, and a malformed description is refused clearly."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from host import protocol as P

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / "firmware" / "core" / "protocol.h"


def _gen_header():
    spec = importlib.util.spec_from_file_location(
        "gen_header", ROOT / "firmware" / "protocol" / "gen_header.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _defines(text: str) -> dict[str, str]:
    return dict(re.findall(r"^#define (TP_\w+) (\S+)", text, re.M))


def test_committed_header_is_what_the_description_gives():
    fresh = _gen_header().header(P.load_description())
    assert HEADER.read_text() == fresh, (
        "firmware/core/protocol.h is stale: regenerate it with `make -C firmware generate`"
    )


def test_header_constants_follow_the_description():
    d = _defines(HEADER.read_text())
    for cls in P.MESSAGES:
        name = cls.SPEC.c_name
        assert int(d[f"TP_{name}"].rstrip("u"), 16) == cls.TYPE
        assert d[f"TP_{name}_LEN"] == f"{cls.LENGTH}u"
        for f in cls.SPEC.fields:
            assert d[f"TP_{name}_{f.name.upper()}_OFFSET"] == f"{f.offset}u"
    assert d["TP_DEFINITION_HASH"] == f"0x{P.DEFINITION_HASH:08X}u"
    assert d["TP_E_BAD_LENGTH"] == f"{P.E_BAD_LENGTH}u"
    assert d["TP_MAX_WIRE"] == "(TP_MAX_ENCODED" and P.MAX_WIRE == 64


DRIVER_C = r"""
#include <stdio.h>
#include "device.h"

static void show(const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++)
        printf("%02x", p[i]);
    printf("\n");
}

/* Sends `wire` to the device byte by byte and prints the request and the reply. */
static void exchange(tp_device_t *d, const uint8_t *wire, size_t n)
{
    uint8_t out[TP_MAX_WIRE];
    size_t r = 0;
    for (size_t i = 0; i < n; i++)
        r += tp_device_rx_byte(d, wire[i], 7, out + r, sizeof out - r);
    show(wire, n);
    show(out, r);
}

int main(void)
{
    tp_device_t d;
    uint8_t wire[TP_MAX_WIRE], p[TP_CONFIG_LEN];
    tp_device_init(&d, TP_RESET_POWER_ON, 1);
    TP_CONFIG_DEADMAN_MS_PUT(p, 1000);
    exchange(&d, wire, tp_frame_build(1, TP_CONFIG, p, TP_CONFIG_LEN, wire, sizeof wire));
    exchange(&d, wire, tp_frame_build(2, TP_STATUS, NULL, 0, wire, sizeof wire));
    return 0;
}
"""

EMULATOR_PY = r"""
import json, sys
from host import protocol as P
from host.sil_core import DeviceCore

c_lines = sys.stdin.read().split()
core = DeviceCore()
requests = [P.encode_message(P.Config(1000), 1), P.encode_message(P.Status(), 2)]
replies = [b"".join(core.rx_byte(b, 7) for b in w) for w in requests]
status = P.decode_message(bytes.fromhex(c_lines[3]))[1]
print(json.dumps({
    "module": P.__file__,
    "lengths": [P.Config.LENGTH, P.StatusInfo.LENGTH],
    "hash": P.DEFINITION_HASH,
    "requests": [w.hex() for w in requests],
    "replies": [r.hex() for r in replies],
    "status": P.message_fields(status),
}))
"""


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs a C compiler")
def test_a_payload_length_change_reaches_firmware_emulator_and_host(tmp_path):
    # A copy of the tree's protocol parts, with two fields widened in its description.
    (tmp_path / "host").mkdir()
    for name in ("__init__.py", "protocol.py", "sil_core.py", "protocol.json"):
        shutil.copy(ROOT / "host" / name, tmp_path / "host" / name)
    shutil.copytree(ROOT / "firmware" / "core", tmp_path / "firmware" / "core")
    (tmp_path / "firmware" / "protocol").mkdir()
    shutil.copy(ROOT / "firmware/protocol/gen_header.py", tmp_path / "firmware/protocol")
    desc_path = tmp_path / "host" / "protocol.json"
    desc = json.loads(desc_path.read_text())
    for m in desc["messages"]:
        for f in m["fields"]:
            if (m["name"], f["name"]) in (("Config", "deadman_ms"), ("StatusInfo", "rx_frames")):
                f["type"] = "u32"
    desc_path.write_text(json.dumps(desc))

    # Rebuild: the generator writes the header, the C core is compiled against it.
    header = tmp_path / "firmware" / "core" / "protocol.h"
    gen = tmp_path / "firmware" / "protocol" / "gen_header.py"
    subprocess.run([sys.executable, str(gen), str(desc_path), str(header)], check=True)
    d = _defines(header.read_text())
    assert (d["TP_CONFIG_LEN"], d["TP_STATUS_INFO_LEN"]) == ("4u", "20u")
    assert d["TP_STATUS_INFO_CRC_ERRORS_OFFSET"] == "12u"  # shifted by the wider rx_frames
    assert d["TP_MAX_REPLY_LEN"] == "20u"
    assert d["TP_DEFINITION_HASH"] != f"0x{P.DEFINITION_HASH:08X}u"
    core = tmp_path / "firmware" / "core"
    (core / "driver.c").write_text(DRIVER_C)
    exe = tmp_path / "driver"
    sources = [str(core / n) for n in ("driver.c", "cobs.c", "crc16.c", "frame.c", "device.c")]
    subprocess.run(
        ["cc", "-std=c99", "-Wall", "-Werror", f"-I{core}", "-o", str(exe), *sources], check=True
    )
    c_lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout

    # The emulator and the host codec of the copy, fed the same commands.
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            f"import sys; sys.path.insert(0, {str(tmp_path)!r})\n" + EMULATOR_PY,
        ],
        input=c_lines,
        capture_output=True,
        text=True,
        check=True,
    )
    py = json.loads(r.stdout)
    assert py["module"].startswith(str(tmp_path))
    assert py["lengths"] == [4, 20]
    assert d["TP_DEFINITION_HASH"] == f"0x{py['hash']:08X}u"
    c = c_lines.split()
    assert py["requests"] == [c[0], c[2]], "host and firmware build the same frames"
    assert py["replies"] == [c[1], c[3]], "the emulator answers byte for byte as the firmware"
    assert py["status"]["rx_frames"] == 2 and py["status"]["deadman_ms"] == 1000
    # and the tree's own host refuses such a device by its definition hash
    assert py["hash"] != P.DEFINITION_HASH


def _description() -> dict:
    return json.loads(P.DESCRIPTION_PATH.read_text())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["messages"][1]["fields"][0].update(type="u12"), r"SetValves.mask: type 'u12'"),
        (lambda d: d["messages"][1].update(type="0x85"), r"SetValves: type 0x85 of a h2d"),
        (
            lambda d: d["messages"][2].update(type="0x02"),
            r"Status: name or type 0x02 is used twice",
        ),
        (lambda d: d["messages"][0].update(reply="Nope"), r"Hello: reply 'Nope' is no d2h"),
        (lambda d: d["faults"].update(deadman=3), r"faults.deadman = 3 is not a single bit"),
        (
            lambda d: d["messages"][9]["fields"].extend(
                [{"name": f"x{i}", "type": "u32"} for i in range(10)]
            ),
            r"StatusInfo: payload of 58 bytes exceeds the 57-byte maximum",
        ),
        (lambda d: d.update(format="other/1"), r"not a 'truss-protocol-description/1' document"),
    ],
)
def test_malformed_description_is_refused_naming_the_fault(change, message):
    doc = _description()
    change(doc)
    with pytest.raises(P.DescriptionError, match=message):
        P.parse_description(doc, "test.json")


def test_clashing_c_names_are_refused():
    doc = _description()
    doc["constants"]["set_valves_len"] = 3
    with pytest.raises(P.DescriptionError, match="TP_SET_VALVES_LEN is made twice"):
        _gen_header().header(P.parse_description(doc, "test.json"))


def test_generator_reports_a_bad_description_in_one_line(tmp_path):
    bad = tmp_path / "protocol.json"
    bad.write_text("{")
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "firmware/protocol/gen_header.py"),
            str(bad),
            str(tmp_path / "h"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    assert r.stderr.startswith("gen_header.py: ") and "not valid JSON" in r.stderr
    assert not (tmp_path / "h").exists()


def test_protocol_md_tables_match_the_description():
    """PROTOCOL.md describes the messages in prose; its tables must say what the file says."""
    text = (ROOT / "firmware" / "PROTOCOL.md").read_text()
    rows = [
        [cell.strip() for cell in line.strip("|").split("|")]
        for line in text.splitlines()
        if re.match(r"\| 0x[0-9A-F]{2} \| [A-Z_]+ \|", line)
    ]
    assert len(rows) == len(P.MESSAGES)
    for (type_, name, direction, payload, reply), cls in zip(rows, P.MESSAGES, strict=True):
        spec = cls.SPEC
        assert (int(type_, 16), name) == (spec.type, spec.c_name)
        assert direction == ("host → dev" if spec.direction == "h2d" else "dev → host"), name
        if "see below" in payload:
            assert f"({spec.length} bytes)" in payload, name
            payload = re.search(rf"\*\*{name}\*\*: (.*?)\n\n", text, re.S).group(1)
        fields = re.findall(r"(\w+):(u\d+)\b", payload)
        assert fields == [(f.name, f.type) for f in spec.fields], name
        assert reply.split(",")[0].strip() == (
            P.DESCRIPTION.message(spec.reply).c_name if spec.reply else ""
        ), name
    for title, table in (
        ("ERROR code", P.DESCRIPTION.error_codes),
        ("fault bit", P.DESCRIPTION.faults),
        ("reset_cause", P.DESCRIPTION.reset_causes),
    ):
        block = text[text.index(f"| {title} | name |") :].split("\n\n")[0]
        rows = re.findall(r"^\| (\w+) \| (\w+) \|", block, re.M)
        got = {n: int(v, 0) for v, n in rows if n != "name"}
        assert got == table, title
    c = P.DESCRIPTION.constants
    assert (
        f"{c['deadman_min_ms']}..{c['deadman_max_ms']} ms (default {c['deadman_default_ms']}"
        in text
    )
    assert f"`magic:u16` = 0x{c['wdt_test_magic']:04X}" in text
