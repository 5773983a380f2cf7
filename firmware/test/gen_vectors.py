"""Turns protocol/vectors.json into a C header of static arrays for test_core.c (stdlib only).

usage: gen_vectors.py vectors.json out.h"""

import json
import sys


def arr(name, hexstr):
    data = bytes.fromhex(hexstr)
    body = ", ".join(f"0x{b:02x}" for b in data) or "0"
    return f"static const uint8_t {name}[] = {{{body}}};\n", len(data)


def cstr(s):
    return json.dumps(s)  # a JSON string is a valid C string literal for ASCII text


def main(src, dst):
    doc = json.load(open(src))
    out = [
        "/* generated from protocol/vectors.json by test/gen_vectors.py; do not edit */\n",
        '#include <stddef.h>\n#include <stdint.h>\n#include "vec_types.h"\n',
    ]
    out.append(f"#define VEC_DEFINITION_HASH {doc['definition_hash']}u\n")
    out.append(f"static const char vec_definition_text[] = {cstr(doc['definition_text'])};\n")

    rows = []
    for i, c in enumerate(doc["cobs"]):
        a, na = arr(f"cobs_d{i}", c["decoded"])
        b, nb = arr(f"cobs_e{i}", c["encoded"])
        out += [a, b]
        rows.append(f"{{{cstr(c['name'])}, cobs_d{i}, {na}, cobs_e{i}, {nb}}}")
    out.append("static const vec_cobs_t vec_cobs[] = {" + ", ".join(rows) + "};\n")

    rows = []
    for i, c in enumerate(doc["crc"]):
        a, n = arr(f"crc_d{i}", c["data"])
        out.append(a)
        rows.append(f"{{{cstr(c['name'])}, crc_d{i}, {n}, {c['crc']}}}")
    out.append("static const vec_crc_t vec_crc[] = {" + ", ".join(rows) + "};\n")

    rows = []
    for i, f in enumerate(doc["frames"]):
        a, n = arr(f"fr_w{i}", f["wire"])
        b, m = arr(f"fr_p{i}", f["payload"])
        out += [a, b]
        h2d = 1 if f["direction"] == "h2d" else 0
        rows.append(
            f"{{{cstr(f['name'])}, fr_w{i}, {n}, {f['seq']}, {f['type']}, fr_p{i}, {m}, {h2d}}}"
        )
    out.append("static const vec_frame_t vec_frames[] = {" + ", ".join(rows) + "};\n")

    rows = []
    kinds = {"crc": "VEC_ERR_CRC", "framing": "VEC_ERR_FRAMING"}
    for i, f in enumerate(doc["broken"]):
        a, n = arr(f"br_w{i}", f["wire"])
        out.append(a)
        rows.append(f"{{{cstr(f['name'])}, br_w{i}, {n}, {kinds[f['error']]}}}")
    out.append("static const vec_broken_t vec_broken[] = {" + ", ".join(rows) + "};\n")

    srows = []
    for si, s in enumerate(doc["sessions"]):
        rows = []
        for k, st in enumerate(s["steps"]):
            a, n = arr(f"ss{si}_{k}_send", st.get("send", ""))
            b, m = arr(f"ss{si}_{k}_reply", st.get("reply", ""))
            out += [a, b]
            rows.append(
                f"{{{st['t_ms']}u, {int(st.get('tick', False))}, ss{si}_{k}_send, {n}, "
                f"ss{si}_{k}_reply, {m}, {st.get('mask', -1)}, {st.get('faults', -1)}, "
                f"{st.get('stall', -1)}}}"
            )
        out.append(f"static const vec_step_t ss{si}_steps[] = {{" + ", ".join(rows) + "};\n")
        srows.append(
            f"{{{cstr(s['name'])}, {s['reset_cause']}, {s['mcusr']}, ss{si}_steps, "
            f"{len(s['steps'])}}}"
        )
    out.append("static const vec_session_t vec_sessions[] = {" + ", ".join(srows) + "};\n")
    with open(dst, "w") as f:
        f.write("".join(out))


if __name__ == "__main__":
    main(*sys.argv[1:])
