"""Convert the paper's table facts (../shared/data/table.json) into our truss/1 format.

Run once: python examples/convert_table.py ../shared/data/table.json examples/table.json
"""

import sys

from sim.jsonio import read_json
from sim.truss import save_truss, truss_from_dict


def convert(facts: dict) -> dict:
    """Map the facts file's fields onto truss/1 (reference parameters kept as actuator/control)."""
    ref = facts["reference_parameters"]
    beams = facts["beams"]
    center = next(k for k, b in enumerate(beams) if sorted(b) == [1, 2])  # body beam across y = 0
    groups = {
        "tabletop": facts["tabletop_nodes"],
        "feet": facts["feet_nodes"],
        "body": facts["body_nodes"],
    }
    for i, leg in enumerate(facts["leg_nodes"]):
        groups[f"leg_{i}"] = leg
    return {
        "format": "truss/1",
        "name": facts["name"],
        "about": facts["about"],
        "nodes": facts["nodes"],
        "beams": beams,
        "passive_beams": facts["passive_beams"],
        "groups": groups,
        "front": [1.0, 0.0, 0.0],
        "center_beam": center,
        "actuator": {
            "extended_length_m": ref["beam_max_length_m"],
            "contraction_per_level_m": ref["contraction_per_level_m"],
            "contraction_levels": ref["contraction_levels"],
            "speed_m_per_s": ref["actuation_speed_m_per_s"],
        },
        "control": {"step_seconds": ref["action_time_s"]},
        "channels": {
            "count": facts["channels"],
            "mirror_pairs": facts["channel_mirror"]["pairs"],
            "self_mirrored": facts["channel_mirror"]["self_mirrored"],
        },
        "symmetry": {"plane_normal": [0.0, 1.0, 0.0], "plane_offset_m": 0.0, "tolerance_m": 2e-4},
        "physics": {"friction": ref["friction_coefficient"]},
    }


if __name__ == "__main__":
    src, dst = sys.argv[1], sys.argv[2]
    save_truss(truss_from_dict(convert(read_json(src)), where=src), dst)
    print(f"wrote {dst}")
