"""Writes the values of a calibration (DIR/calibrated.toml, from `osteodrill-server calibrate`)
into the calibrated constants of env-server/sim/src/physics/params.rs, so that they become the
defaults. `cargo test -p osteodrill-lab --test calibration` then checks the two agree.

    python scripts/apply_calibration.py docs/validation/calibrated.toml
"""

import pathlib
import re
import sys

import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PARAMS = ROOT / "env-server" / "sim" / "src" / "physics" / "params.rs"


def constants(fit: dict) -> dict[str, float]:
    mid = lambda i: 0.5 * (i[0] + i[1])
    hw = lambda i: (i[1] - i[0]) / (i[1] + i[0])
    c, b, h, t, bone = fit["cutting"], fit["bit"], fit["hand"], fit["thermal"], fit["bone"]
    cortical = bone["cortical"]
    return {
        "THRUST_SIZE_EXPONENT": c["thrust_size_exponent"],
        "POWER_SIZE_EXPONENT": c["power_size_exponent"],
        "THRUST_SPEED_EXPONENT": c["thrust_speed_exponent"],
        "POWER_SPEED_EXPONENT": c["power_speed_exponent"],
        "CORTICAL_KS_MID_PA": mid(cortical["ks_pa"]),
        "CORTICAL_KP_MID_J_PER_M3": mid(cortical["kp_j_per_m3"]),
        "CORTICAL_KS_HALF_WIDTH": hw(cortical["ks_pa"]),
        "CORTICAL_KP_HALF_WIDTH": hw(cortical["kp_j_per_m3"]),
        "CORTICAL_TEXTURE_REL_STD": cortical["texture_rel_std"],
        "TEXTURE_LENGTH_M": bone["texture_length_m"],
        "POWER_TEXTURE_RATIO": bone["power_texture_ratio"],
        "BOVINE_FACTOR": bone["bovine_factor"],
        "PORCINE_FACTOR": bone["porcine_factor"],
        "BLUNT_THRUST_FACTOR": b["blunt_thrust_factor"],
        "BLUNT_POWER_FACTOR": b["blunt_power_factor"],
        "ARM_DAMPING_MID": mid(h["arm_damping_n_s_per_m"]),
        "REACTION_MID_S": mid(h["reaction_time_s"]),
        "NOVICE_DAMPING_FACTOR": h["novice_damping_factor"],
        "NOVICE_REACTION_FACTOR": h["novice_reaction_factor"],
        "HEAT_CAPACITY_J_PER_K": t["capacity_j_per_k"],
        "CONDUCTANCE_W_PER_K": t["conductance_w_per_k"],
        "IRRIGATION_CONDUCTANCE_W_PER_K": t["irrigation_conductance_w_per_k"],
    }


def main(path: str) -> None:
    fit = tomllib.loads(pathlib.Path(path).read_text())
    src = PARAMS.read_text()
    for name, value in constants(fit).items():
        src, n = re.subn(rf"(pub const {name}: f64 = )[^;]+;", lambda m, value=value: f"{m.group(1)}{value!r};", src)
        if n != 1:
            sys.exit(f"{PARAMS}: no constant {name}")
    PARAMS.write_text(src)
    print(f"wrote {len(constants(fit))} calibrated constants into {PARAMS.relative_to(ROOT)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "docs" / "validation" / "calibrated.toml"))
