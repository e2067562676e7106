//! What a driller remembers of the bone, computed from the readings alone: the resistance
//! under the drill (thrust per feed per revolution), its peak, the hard layers met and the
//! profile felt behind the apex. Both tasks observe it (`FeedControl` per decision period
//! from the guide's speed, `Breakthrough` from the feed position's rate).
//!
//! The resistance is the mean thrust over the feed per revolution f = 2π·v/ω ([`FeedLaw`]):
//! were thrust proportional to f (docs/model.md eq. 3 without the size effect) this would be
//! the bone's hardness under the drill, tan κ·Σ w_i·K_s,i, whatever the feed and speed — about
//! 1.6e6 N/m for a default cortex under the whole cone, 1.6e5 in cancellous bone, 0 in soft
//! tissue. With the chip-thickness size effect thrust grows as f^(1 − m_s), so `FeedControl`
//! (whose guide feeds steadily) reads it linearly and `Breakthrough` (whose hand slows down in
//! a cortex) refers it to f₁ by a measured exponent ([`FeedLaw::Power`]).

use crate::checks::{count_at_most, same, within, Checked};

/// Depths behind the apex at which the felt profile is observed (m), with their fields.
pub(crate) const BEHIND: [(f64, &str, &str); 8] = [
    (
        1e-3,
        "felt_behind_1mm",
        "resistance fraction felt 1 mm behind the apex",
    ),
    (
        2e-3,
        "felt_behind_2mm",
        "resistance fraction felt 2 mm behind the apex",
    ),
    (
        3e-3,
        "felt_behind_3mm",
        "resistance fraction felt 3 mm behind the apex",
    ),
    (
        4e-3,
        "felt_behind_4mm",
        "resistance fraction felt 4 mm behind the apex",
    ),
    (
        6e-3,
        "felt_behind_6mm",
        "resistance fraction felt 6 mm behind the apex",
    ),
    (
        8e-3,
        "felt_behind_8mm",
        "resistance fraction felt 8 mm behind the apex",
    ),
    (
        12e-3,
        "felt_behind_12mm",
        "resistance fraction felt 12 mm behind the apex",
    ),
    (
        16e-3,
        "felt_behind_16mm",
        "resistance fraction felt 16 mm behind the apex",
    ),
];

/// Bounds of a `resistance_n_per_m` observation, N/m: a 1.7 GPa cortex with texture under
/// the whole cone reads ~3e6; the low side leaves room for noise at slow feeds.
pub(crate) const RESISTANCE_BOUNDS: (f32, f32) = (-1e6, 5e6);

/// Cell of the felt profile, m; the profile covers depths 0 … 0.1 m (the position range).
const PROFILE_CELL_M: f64 = 0.25e-3;
const PROFILE_CELLS: usize = 400;
/// Cells of the profile held: the 24 mm up to the deepest cell read so far. The observation
/// looks at most 16 mm and a cell (65 cells) behind the apex, so what it sees is the whole
/// profile's as long as the apex is never more than 7.5 mm (30 cells) above the deepest
/// reading: a drill does not back out that far within an episode (FeedControl's feed is never
/// negative), and held to this window the memory is 768 bytes instead of 3.2 KB per env.
/// Further back than the window, the profile reads 0, as an unread cell does.
const HELD_CELLS: usize = 96;

/// How the resistance divides the thrust by the feed per revolution f = 2π·v/ω.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FeedLaw {
    /// Thrust over f: docs/model.md eq. 3 read as linear in f (`FeedControl`).
    Linear,
    /// Thrust over f₁·(f/f₁)^e, N/m: the thrust referred to the feed per revolution f₁ by a
    /// thrust–feed exponent e (measured bone: thrust ∝ v^0.67…0.82), so that a hand that slows
    /// down in a cortex does not read a harder bone; at f = f₁ it is the linear reading.
    Power {
        exponent: f64,
        reference_feed_per_rev_m: f64,
    },
}

/// How the hard-layer count tells a rise (into a hard layer) and a fall (out of it): the
/// rule is part of a task version's behaviour, so the older rule stays for the versions that
/// count by it (FeedControl-v2, Breakthrough-v3 and -v4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) enum LayerRule {
    /// A rise above 75 % of the peak so far; a fall below 60 % of the peak so far.
    Peak,
    /// A rise above 75 % of the peak so far, or above half of it and 3× the lowest reading
    /// since the fall; a fall below 60 % of the layer's own peak (see [`Felt::update`]).
    Contrast,
}

/// A change of layer the count saw in one update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LayerEvent {
    /// First contact, or the resistance climbed back (see [`Felt::update`]): a hard layer.
    Rise,
    /// The resistance fell below 60 % of its layer's peak: out of the hard layer.
    Fall,
}

/// The driller's memory.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub(crate) struct Felt {
    /// Resistance read at each depth cell of the window, N/m (0 where none was read): cell i
    /// in slot i mod [`HELD_CELLS`].
    #[serde(with = "held_profile")]
    profile: [f64; HELD_CELLS],
    /// One past the deepest cell read so far: the window is cells top − HELD_CELLS … top − 1.
    top: usize,
    /// Largest mean thrust so far, N.
    pub peak_thrust_n: f64,
    /// Last resistance read while cutting, N/m.
    pub resistance_n_per_m: f64,
    /// Largest resistance so far, N/m.
    pub peak_resistance_n_per_m: f64,
    /// Hard layers met so far.
    pub layers: u32,
    /// How the count reads a rise and a fall (the task version's).
    rule: LayerRule,
    soft: bool,
    /// Largest resistance since the last rise, N/m: a fall is a reading below 60 % of it.
    layer_peak_n_per_m: f64,
    /// Smallest resistance since the last fall, N/m: a rise can be 3× above it.
    trough_n_per_m: f64,
}

impl Felt {
    /// First contact, N/m: an eighth of a default cortex, four times the hardest soft tissue.
    const CONTACT_N_PER_M: f64 = 2e5;
    // 75 % / 60 %, not a wider band: a pedicle's cancellous core reads about half of its thin
    // walls' peak (their lips never all engage at once), and a 30 % "soft" threshold missed
    // the second wall in a third of pedicles; tighter than 15 % and cancellous texture counts.
    const HARD: f64 = 0.75;
    const SOFT: f64 = 0.6;
    // [`LayerRule::Contrast`]: a rise is also a reading above half the peak and 3× the lowest
    // since the fall, and a fall is against the layer's own peak (since its rise), not the
    // peak so far: a layer that stands out from what surrounds it counts even where it is
    // softer than the hardest one felt. A pedicle's walls (0.5–1.5 mm) are thinner than the
    // drill's cone (1.6 mm high at the default 90° point), so the far wall reads 0.5–0.7 of
    // the near wall's peak and 75 % of the peak alone misses it. 3× and the half: a pedicle's
    // cancellous core varies by less than 3× and stays under half the peak, and a long bone's
    // marrow reads near 0 (what was measured: docs/results/task-design.md).
    const OVER_TROUGH: f64 = 3.0;
    const FLOOR: f64 = 0.5;
    /// `FeedControl`: below this fraction of the largest feed the feed per revolution is too
    /// small to divide by (the thrust noise would dominate).
    pub const MIN_FEED_FRACTION: f64 = 0.04;
    /// Below this the shaft is barely turning, rad/s.
    const MIN_OMEGA_RAD_S: f64 = 5.0;

    pub fn new(rule: LayerRule) -> Self {
        Self {
            profile: [0.0; HELD_CELLS],
            top: 0,
            peak_thrust_n: 0.0,
            resistance_n_per_m: 0.0,
            peak_resistance_n_per_m: 0.0,
            layers: 0,
            rule,
            soft: false,
            layer_peak_n_per_m: 0.0,
            trough_n_per_m: 0.0,
        }
    }

    /// Forgets everything but the rule, keeping the profile's allocation.
    pub fn reset(&mut self) {
        self.profile.fill(0.0);
        self.top = 0;
        (
            self.peak_thrust_n,
            self.resistance_n_per_m,
            self.peak_resistance_n_per_m,
            self.layers,
            self.soft,
            self.layer_peak_n_per_m,
            self.trough_n_per_m,
        ) = (0.0, 0.0, 0.0, 0, false, 0.0, 0.0);
    }

    /// Loads a restored memory against `start` (the task version's, fresh): the rule is the
    /// version's; every resistance inside the range a reading is clamped to (the peak not
    /// negative: it starts at 0), the window's top inside the profile, no more layers met
    /// than the `steps` read so far (at most one per reading), and the peak thrust between 0
    /// and the thrust sensor's top (`thrust_max`: it is the peak of the readings' means).
    pub(crate) fn adopt(&mut self, start: &Felt, steps: u32, thrust_max: f64) -> Checked {
        same("rule", &self.rule, &start.rule)?;
        let (lo, hi) = (
            f64::from(RESISTANCE_BOUNDS.0),
            f64::from(RESISTANCE_BOUNDS.1),
        );
        if let Some(i) = self.profile.iter().position(|r| !(lo..=hi).contains(r)) {
            within(&format!("profile[{i}]"), self.profile[i], lo, hi)?;
        }
        count_at_most(
            "top",
            self.top as u64,
            PROFILE_CELLS as u64,
            "the profile's cells",
        )?;
        within("resistance_n_per_m", self.resistance_n_per_m, lo, hi)?;
        within(
            "peak_resistance_n_per_m",
            self.peak_resistance_n_per_m,
            0.0,
            hi,
        )?;
        within("layer_peak_n_per_m", self.layer_peak_n_per_m, lo, hi)?;
        within("trough_n_per_m", self.trough_n_per_m, lo, hi)?;
        within(
            "peak_thrust_n",
            self.peak_thrust_n,
            0.0,
            thrust_max.max(0.0),
        )?;
        count_at_most(
            "layers",
            u64::from(self.layers),
            u64::from(steps),
            "one per step at most",
        )
    }

    /// The profile cell of a depth, if inside the profile.
    fn cell(depth_m: f64) -> Option<usize> {
        (depth_m >= 0.0)
            .then(|| (depth_m / PROFILE_CELL_M) as usize)
            .filter(|&i| i < PROFILE_CELLS)
    }

    /// One period's mean thrust, feed speed and shaft speed at the feed position `depth_m`,
    /// the resistance read by `law`. Below `min_feed_m_s` (or a shaft barely turning) the
    /// resistance keeps its last value, so a stopped drill still knows whether bone was under
    /// it when it stopped. Under [`LayerRule::Contrast`] the count rises (a hard layer) when the
    /// resistance, after a fall, climbs above 75 % of its peak so far, or above half of it and
    /// 3× its lowest since the fall, and falls when it drops below 60 % of the layer's own
    /// peak; under [`LayerRule::Peak`] it rises above 75 % and falls below 60 % of the peak so far.
    pub fn update(
        &mut self,
        thrust_n: f64,
        feed_m_s: f64,
        omega_rad_s: f64,
        min_feed_m_s: f64,
        depth_m: f64,
        law: FeedLaw,
    ) -> Option<LayerEvent> {
        self.peak_thrust_n = self.peak_thrust_n.max(thrust_n);
        if feed_m_s < min_feed_m_s || omega_rad_s < Self::MIN_OMEGA_RAD_S {
            return None;
        }
        let r = match law {
            FeedLaw::Linear => thrust_n * omega_rad_s / (std::f64::consts::TAU * feed_m_s),
            FeedLaw::Power {
                exponent,
                reference_feed_per_rev_m: f1,
            } => {
                let f = std::f64::consts::TAU * feed_m_s / omega_rad_s;
                thrust_n / (f1 * (f / f1).powf(exponent))
            }
        };
        self.resistance_n_per_m = r.clamp(
            f64::from(RESISTANCE_BOUNDS.0),
            f64::from(RESISTANCE_BOUNDS.1),
        );
        if let Some(i) = Self::cell(depth_m) {
            self.write(i, self.resistance_n_per_m);
        }
        let peak = self.peak_resistance_n_per_m;
        let (rises, fall_from) = match self.rule {
            LayerRule::Peak => (r > Self::HARD * peak, peak),
            LayerRule::Contrast => (
                r > Self::HARD * peak
                    || (r > Self::FLOOR * peak && r > Self::OVER_TROUGH * self.trough_n_per_m),
                self.layer_peak_n_per_m,
            ),
        };
        let mut event = None;
        if self.layers == 0 {
            if r > Self::CONTACT_N_PER_M {
                self.layers = 1;
                event = Some(LayerEvent::Rise);
            }
        } else if self.soft && rises {
            self.layers += 1;
            self.soft = false;
            event = Some(LayerEvent::Rise);
        } else if !self.soft && r < Self::SOFT * fall_from {
            self.soft = true;
            event = Some(LayerEvent::Fall);
        }
        let read = self.resistance_n_per_m;
        match event {
            Some(LayerEvent::Rise) => self.layer_peak_n_per_m = read,
            Some(LayerEvent::Fall) => self.trough_n_per_m = read,
            None if self.soft => self.trough_n_per_m = self.trough_n_per_m.min(read),
            None => self.layer_peak_n_per_m = self.layer_peak_n_per_m.max(read),
        }
        self.peak_resistance_n_per_m = peak.max(read);
        event
    }

    /// `r` over the peak resistance so far, in [−1, 1]; 0 before the first contact.
    pub fn fraction(&self, r: f64) -> f64 {
        if self.layers == 0 {
            0.0
        } else {
            (r / self.peak_resistance_n_per_m).clamp(-1.0, 1.0)
        }
    }

    /// Cell `i` of the profile reads `r`. Entering cells below the window clears their slots
    /// (they held cells a window above); a cell above the window is not kept.
    fn write(&mut self, i: usize, r: f64) {
        if i >= self.top {
            for j in self.top.max((i + 1).saturating_sub(HELD_CELLS))..=i {
                self.profile[j % HELD_CELLS] = 0.0;
            }
            self.top = i + 1;
        }
        if i + HELD_CELLS >= self.top {
            self.profile[i % HELD_CELLS] = r;
        }
    }

    /// What cell `i` of the profile read: 0 if never, or if it is above the window.
    fn read(&self, i: usize) -> f64 {
        if i < self.top && i + HELD_CELLS >= self.top {
            self.profile[i % HELD_CELLS]
        } else {
            0.0
        }
    }

    /// The resistance fraction felt `behind_m` behind the apex at `depth_m` (0 for air).
    pub fn behind(&self, depth_m: f64, behind_m: f64) -> f64 {
        Self::cell(depth_m - behind_m).map_or(0.0, |i| self.fraction(self.read(i)))
    }
}

/// serde for the held profile (serde's arrays stop at 32 elements): a sequence of
/// [`HELD_CELLS`] values, refused at any other length.
mod held_profile {
    use super::HELD_CELLS;
    use serde::{de::Error, Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(p: &[f64; HELD_CELLS], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(p.iter())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; HELD_CELLS], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        let n = v.len();
        v.try_into()
            .map_err(|_| D::Error::invalid_length(n, &"the felt profile's 96 cells"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The whole profile as it was kept before the window: every cell's last reading.
    struct Whole([f64; PROFILE_CELLS]);

    impl Whole {
        fn behind(&self, felt: &Felt, depth_m: f64, behind_m: f64) -> f64 {
            Felt::cell(depth_m - behind_m).map_or(0.0, |i| felt.fraction(self.0[i]))
        }
    }

    #[test]
    fn the_window_reads_as_the_whole_profile_while_the_drill_backs_out_less_than_7_5_mm() {
        for seed in 0..50 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (mut felt, mut whole) =
                (Felt::new(LayerRule::Contrast), Whole([0.0; PROFILE_CELLS]));
            let (mut depth, mut deepest) = (-1e-3f64, f64::NEG_INFINITY);
            for _ in 0..3000 {
                // Mostly forward, sometimes fast (skipping cells), sometimes back out by up to
                // 7 mm from the deepest reading; some periods too slow to read anything.
                depth = match rng.random_range(0..20) {
                    0 => (deepest - rng.random_range(0.0..7e-3)).max(depth - 7e-3),
                    1 => depth + rng.random_range(0.0..3e-3),
                    _ => depth + rng.random_range(0.0..0.2e-3),
                };
                let feed = if rng.random_range(0..5) == 0 {
                    0.0
                } else {
                    1e-3
                };
                let thrust = rng.random_range(0.0..60.0);
                felt.update(thrust, feed, 100.0, 1e-4, depth, FeedLaw::Linear);
                if feed > 0.0 {
                    deepest = deepest.max(depth);
                    if let Some(i) = Felt::cell(depth) {
                        whole.0[i] = felt.resistance_n_per_m;
                    }
                }
                for (b, ..) in BEHIND {
                    assert_eq!(
                        felt.behind(depth, b).to_bits(),
                        whole.behind(&felt, depth, b).to_bits(),
                        "seed {seed}, depth {depth}, {b} behind"
                    );
                }
            }
        }
    }

    #[test]
    fn a_reading_more_than_the_window_back_reads_zero_and_a_reset_forgets() {
        let mut felt = Felt::new(LayerRule::Contrast);
        // A cortex read at 1 mm, then the drill at 40 mm: 1 mm is 39 mm back, out of the window.
        felt.update(50.0, 1e-3, 100.0, 1e-4, 1e-3, FeedLaw::Linear);
        assert!(felt.behind(2e-3, 1e-3) > 0.9);
        felt.update(5.0, 1e-3, 100.0, 1e-4, 40e-3, FeedLaw::Linear);
        assert_eq!(felt.behind(2e-3, 1e-3), 0.0);
        felt.reset();
        felt.update(50.0, 1e-3, 100.0, 1e-4, 0.5e-3, FeedLaw::Linear);
        assert_eq!(
            felt.behind(40e-3, 0.0),
            0.0,
            "cell 160 never read since the reset"
        );
    }

    #[test]
    fn the_power_law_reads_a_size_effect_bone_the_same_at_any_feed_and_the_linear_law_does_not() {
        // A bone with thrust = C·f₁·(f/f₁)^0.75 (size exponent 0.25), C = 1.6e6 N/m, at 100 rad/s:
        // referred by the exponent 0.75 it reads C at every feed; the linear law reads
        // C·(f/f₁)^−0.25, 1.28× C at 0.3 of the feed that reads 1.07× C at 0.8 of it.
        let law = FeedLaw::Power {
            exponent: 0.75,
            reference_feed_per_rev_m: 0.12e-3,
        };
        let (c, f1, omega) = (1.6e6, 0.12e-3, 100.0);
        for feed_m_s in [0.1e-3, 0.3e-3, 1e-3, 3e-3] {
            let f = std::f64::consts::TAU * feed_m_s / omega;
            let thrust = c * f1 * (f / f1).powf(0.75);
            let mut felt = Felt::new(LayerRule::Contrast);
            felt.update(thrust, feed_m_s, omega, 1e-5, 1e-3, law);
            assert!(
                (felt.resistance_n_per_m / c - 1.0).abs() < 1e-12,
                "{feed_m_s}: {}",
                felt.resistance_n_per_m
            );
            felt.update(thrust, feed_m_s, omega, 1e-5, 1e-3, FeedLaw::Linear);
            let expected = (f / f1).powf(-0.25);
            assert!(
                (felt.resistance_n_per_m / c - expected).abs() < 1e-12,
                "{feed_m_s}: {}",
                felt.resistance_n_per_m
            );
        }
        // A hand slowing from 0.8 to 0.3 mm/s through one uniform cortex: the linear reading
        // climbs by (0.8/0.3)^0.25 = 1.278, so a later reading at 0.8 mm/s is 0.78 of the peak,
        // and a dip to 0.6 of it is 0.47 of it: one noisy dip and rise away from a phantom
        // layer. The power law reads one layer at every feed.
        let mut felt = Felt::new(LayerRule::Contrast);
        for k in 0..=50 {
            let feed_m_s = 0.8e-3 - 0.5e-3 * f64::from(k) / 50.0;
            let f = std::f64::consts::TAU * feed_m_s / omega;
            felt.update(
                c * f1 * (f / f1).powf(0.75),
                feed_m_s,
                omega,
                1e-5,
                1e-3 + 1e-5 * f64::from(k),
                law,
            );
        }
        assert_eq!(felt.layers, 1);
        assert!((felt.peak_resistance_n_per_m / c - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_contrast_rule_counts_a_far_wall_softer_than_the_near_one_and_not_a_textured_core() {
        // Read linearly at 1 mm/s and 100 rad/s, f = 2π·1e-3/100 = 62.8 µm/rev, so a thrust of
        // R·f reads R. A pedicle: a near wall at 1.6 MN/m; a core at 0.25–0.7 (its highest 2.8×
        // its lowest, under 3×, and under half the peak, 0.8: no rise); a far wall at 0.9, 0.56
        // of the peak (under 75 %, 1.2: the old peak-only rule never counted it) and 3.6× the
        // core's lowest (over 0.5 of the peak and 3× the trough: a rise); inside the far wall a
        // dip to 0.6, 0.67 of the wall's own peak (over 60 %: no fall, where a fall against the
        // peak so far, 0.6 < 0.96, would have been one); then soft tissue, 0: a fall.
        let f = std::f64::consts::TAU * 1e-3 / 100.0;
        let profile_mn_per_m = [
            (1.6, 1, Some(LayerEvent::Rise)),
            (1.6, 1, None),
            (0.25, 1, Some(LayerEvent::Fall)),
            (0.7, 1, None),
            (0.3, 1, None),
            (0.7, 1, None),
            (0.9, 2, Some(LayerEvent::Rise)),
            (0.6, 2, None),
            (0.9, 2, None),
            (0.0, 2, Some(LayerEvent::Fall)),
        ];
        let mut felt = Felt::new(LayerRule::Contrast);
        for (k, (r, layers, event)) in profile_mn_per_m.into_iter().enumerate() {
            let depth_m = 1e-3 * (k + 1) as f64;
            let got = felt.update(r * 1e6 * f, 1e-3, 100.0, 1e-5, depth_m, FeedLaw::Linear);
            assert_eq!(got, event, "reading {k}: {r} MN/m");
            assert_eq!(felt.layers, layers, "reading {k}: {r} MN/m");
        }
    }
}
