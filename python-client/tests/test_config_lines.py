"""``bench-detectors`` prints the hand configuration readably: ``name = value unit`` lines."""

import math

from osteodrill.cli.bench_detectors import config_lines


def test_a_table_prints_as_aligned_lines_with_4_digits_and_the_units_of_the_suffixes():
    table = {
        "arm_damping_n_s_per_m": [1169.972109675832, 1949.9535161263864],
        "reaction_time_s": [0.0946737956812996, 0.1420106935219494],
        "spindle_speed_rad_s": [52.35987755982988, 209.43951023931953],
        "force_n": [60.0, 85.0],
        "perceive_fraction": 0.6,
        "experience": "experienced",
        "feels_torque": True,
    }
    lines = config_lines(table, "hand")
    assert lines == [
        "hand.arm_damping_n_s_per_m = [1170, 1950] N·s/m",
        "hand.reaction_time_s       = [0.09467, 0.142] s",
        "hand.spindle_speed_rad_s   = [52.36, 209.4] rad/s",
        "hand.force_n               = [60, 85] N",
        "hand.perceive_fraction     = 0.6",
        "hand.experience            = experienced",
        "hand.feels_torque          = true",
    ]


def test_every_number_keeps_4_significant_digits():
    for v in (1234.5678, 0.000123456, 98765432.1, 1.0):
        (line,) = config_lines({"x_m": v}, "t")
        shown = float(line.split("= ")[1].removesuffix(" m"))
        assert math.isclose(shown, v, rel_tol=5e-4) and len(line.split("= ")[1]) <= len("1.235e+04 m")
