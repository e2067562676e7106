//! What the surgeon's finger feels of the haptic torque Tm on the trigger (the rule of
//! [`FingerParams`]): a drop below the level it has adapted to larger than the generalised
//! Weber law's just-noticeable difference.

use crate::checks::{same, within_field, Checked};
use crate::physics::params::FingerParams;
use crate::tasks::detector::LowPass;

/// The finger's state over one episode.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Finger {
    jnd: f64,
    floor_nm: f64,
    level: LowPass,
    /// Per-cycle relaxation of the reference towards a lower level: 1 − e^(−period/adaptation).
    relax: f64,
    /// The level adapted to, N·m (NaN until armed).
    reference_nm: f64,
}

impl Finger {
    pub fn new(p: &FingerParams, period_s: f64) -> Self {
        Self {
            jnd: p.torque_jnd,
            floor_nm: p.torque_floor_nm,
            level: LowPass::new(p.filter_s, period_s),
            relax: 1.0 - (-period_s / p.adaptation_s).exp(),
            reference_nm: f64::NAN,
        }
    }

    /// Loads a restored finger against `start` (fresh, from the session's `[finger]` table):
    /// its threshold, floor, filter and adaptation are `start`'s.
    pub fn adopt(&mut self, start: &Finger) -> Checked {
        same("jnd", &self.jnd, &start.jnd)?;
        same("floor_nm", &self.floor_nm, &start.floor_nm)?;
        same("relax", &self.relax, &start.relax)?;
        within_field("level", self.level.adopt(&start.level))
    }

    /// One haptic cycle's trigger torque `t_m_nm`; `armed` once the whole cone is in the far
    /// cortex. True when the drop is felt: level < reference − jnd·(|reference| + floor).
    ///
    /// Only drops count, and only once armed: like the hand's feel of the thrust, the surgeon
    /// knows which cortex the drill is in, and a rise means harder bone, not a way out.
    pub fn feel(&mut self, t_m_nm: f64, armed: bool) -> bool {
        let level = self.level.update(t_m_nm);
        if !armed {
            return false;
        }
        let r = self.reference_nm;
        // Up at once, down over the adaptation time (the first armed cycle starts it at the level).
        self.reference_nm = if r.is_nan() || level >= r {
            level
        } else {
            r + self.relax * (level - r)
        };
        let r = self.reference_nm;
        level < r - self.jnd * (r.abs() + self.floor_nm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A finger whose level is its input (no low-pass: filter_s = 0 gives a = 1), sampled at 1 kHz.
    fn finger(jnd: f64, floor_nm: f64, adaptation_s: f64) -> Finger {
        Finger::new(
            &FingerParams {
                feels_torque: true,
                torque_jnd: jnd,
                torque_floor_nm: floor_nm,
                filter_s: 0.0,
                adaptation_s,
            },
            1e-3,
        )
    }

    /// The cycle at which a hand-made trace is first felt.
    fn first_felt(f: &mut Finger, trace: &[(f64, bool)]) -> Option<usize> {
        trace.iter().position(|&(t, armed)| f.feel(t, armed))
    }

    #[test]
    fn a_step_past_the_weber_threshold_is_felt_and_a_smaller_one_is_not() {
        // Reference 0.2 N·m, jnd 0.1, floor 0.01: threshold 0.2 − 0.1·0.21 = 0.179 N·m. With a
        // 100 s adaptation the reference relaxes by 1e-5 of the gap per cycle: negligible here.
        let mut trace: Vec<(f64, bool)> = vec![(0.2, true); 5];
        trace.extend([(0.1795, true), (0.1795, true), (0.1785, true), (0.05, true)]);
        assert_eq!(
            first_felt(&mut finger(0.1, 0.01, 100.0), &trace),
            Some(7),
            "0.1795 is above 0.179; 0.1785 is below"
        );
    }

    #[test]
    fn the_floor_makes_a_small_torque_harder_to_feel() {
        // Reference 0.02 N·m: with floor 0 the threshold is 0.018; with floor 0.02, 0.02 − 0.1·0.04 = 0.016.
        let trace = [(0.02, true), (0.017, true), (0.015, true)];
        assert_eq!(first_felt(&mut finger(0.1, 0.0, 100.0), &trace), Some(1));
        assert_eq!(first_felt(&mut finger(0.1, 0.02, 100.0), &trace), Some(2));
    }

    #[test]
    fn nothing_is_felt_before_arming_and_rises_are_not_drops() {
        // A 90 % fall while not armed, then a climb: neither is a drop from an armed reference.
        let trace = [
            (0.2, false),
            (0.02, false),
            (0.05, true),
            (0.1, true),
            (0.2, true),
            (0.2, true),
        ];
        assert_eq!(first_felt(&mut finger(0.1, 0.01, 100.0), &trace), None);
    }

    #[test]
    fn a_slow_drift_is_adapted_to_and_a_fast_drop_is_felt() {
        // A first-order reference following a ramp of relative rate r lags it by r·τ of the
        // level, so (floor 0) a ramp is felt only if r·τ exceeds the jnd. τ = 0.5 s, jnd 0.1:
        // 20 % over 2 s (r = 0.1/s) lags by 0.05 < 0.1, never felt; 20 % over 20 ms
        // (r = 10/s) cannot be followed: felt once the fall passes 10 %, 10 ms in.
        let ramp = |secs: f64| -> Vec<(f64, bool)> {
            let n = (secs * 1e3) as usize;
            let mut t: Vec<(f64, bool)> = vec![(0.2, true); 10];
            t.extend((1..=n).map(|k| (0.2 * (1.0 - 0.2 * k as f64 / n as f64), true)));
            t.extend(vec![(0.16, true); 1000]);
            t
        };
        assert_eq!(first_felt(&mut finger(0.1, 0.0, 0.5), &ramp(2.0)), None);
        let felt =
            first_felt(&mut finger(0.1, 0.0, 0.5), &ramp(0.02)).expect("a fast drop is felt");
        // Level 0.2·(1 − 0.01·k) after k cycles; the reference has relaxed by at most
        // 1 − e^(−k/500) ≈ 2 % of the gap by then, so felt at k = 11 (the fall just past 10 %).
        assert_eq!(felt, 10 + 10, "index 10 is k = 1; k = 11 is index 20");
    }

    #[test]
    fn the_level_is_low_passed() {
        // filter_s = 20 ms at 1 kHz: a = 1 − e^(−1/20) = 0.04877. A step from 0.2 to 0.1 N·m
        // gives level_k = 0.1 + 0.1·(1 − a)^k; threshold 0.2 − 0.1·0.21 = 0.179 (the reference
        // barely relaxes over 100 s): felt when (1 − a)^k < 0.79, k > ln 0.79 / ln(1 − a) = 4.72.
        let mut f = Finger::new(
            &FingerParams {
                feels_torque: true,
                torque_jnd: 0.1,
                torque_floor_nm: 0.01,
                filter_s: 0.02,
                adaptation_s: 100.0,
            },
            1e-3,
        );
        let mut trace = vec![(0.2, true); 10];
        trace.extend(vec![(0.1, true); 20]);
        assert_eq!(
            first_felt(&mut f, &trace),
            Some(10 + 4),
            "index 10 is the first cycle after the step (k = 1)"
        );
    }
}
