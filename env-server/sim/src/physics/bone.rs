//! The bone along the drill path and the cutting integrals over the drill's lips (docs/model.md §3, §5).
//!
//! A bone is a stack of layers along the drill axis. Its cutting constants K_s(z) and K_p(z)
//! are stored per depth cell together with their running integrals, so that the thrust and
//! power integrals over the conical tip are exact and cost O(1) whatever the layering:
//!
//! With the apex at depth x, the lip element at radius r sits at depth z = x − r/tan κ, so
//! r = (x − z)·tan κ and dr = −tan κ dz. Over the cone (z from x − h to x, h = R/tan κ):
//!
//! - thrust coefficient  Σ w_i K_s,i·tan κ = tan κ ∫₀ᴿ K_s dr = tan²κ ∫ K_s(z) dz
//!   and the thrust is F_t = f · that, with f = 2π v/ω the feed per revolution (eq. 3 with
//!   l_i = w_i / sin κ);
//! - power coefficient   2π ∫₀ᴿ K_p r dr = 2π tan²κ ∫ K_p(z)(x − z) dz, and p = v · that
//!   (eq. 4–5: p = Σ K_p,i·MRR_i, MRR_i = v·2π∫_{r in i} r dr).
//!
//! With S = ∫K_s, P = ∫K_p and Q = ∫P: ∫_{x−h}^{x} K_p(z)(x − z) dz = Q(x) − Q(x−h) − h·P(x−h).
//! In one uniform material these give tan κ·R·K_s and πR²·K_p exactly.

use nalgebra::{Rotation3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::Serialize;
use std::f64::consts::PI;

use crate::physics::params::{BoneParams, DrillBitParams, MaterialParams, Site};

/// The layer under the drill apex (ground truth).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum Layer {
    /// Before the first material.
    Air = 0,
    /// Soft tissue over the bone (absent on the default bone).
    SoftNear = 1,
    NearCortex = 2,
    /// Cancellous bone or marrow.
    Medulla = 3,
    FarCortex = 4,
    /// Soft tissue between the far cortex and the critical structure.
    SoftFar = 5,
    /// The nerve or vessel the drill must not reach.
    Critical = 6,
}

impl Layer {
    pub const NAMES: [&'static str; 7] = [
        "air",
        "soft_near",
        "near_cortex",
        "medulla",
        "far_cortex",
        "soft_far",
        "critical",
    ];

    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }
}

/// Cutting constants of one layer, Pa and J/m³, and their texture amplitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct LayerMaterial {
    pub ks_pa: f64,
    pub kp_j_per_m3: f64,
    pub texture_rel_std: f64,
}

/// What was drawn for one bone: the numbers a user reports with an episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct BoneSummary {
    /// Thickness along the drill axis of soft tissue, near cortex, medulla, far cortex,
    /// and the gap to the critical structure, m.
    pub thickness_m: [f64; 5],
    /// Materials of the soft tissue, cortex (both) and medulla.
    pub soft: LayerMaterial,
    pub cortex: LayerMaterial,
    pub medulla: LayerMaterial,
    pub osteoporosis: f64,
    /// Angle between the drill axis and the surface normal, rad.
    pub oblique_angle_rad: f64,
    /// Smear width of the endosteal boundaries along the axis, m.
    pub endosteal_smear_m: f64,
}

/// Per-cell constants and the running integrals at the cell's start.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct Cell {
    /// ∫₀^{z_j} K_s dz, N/m.
    s: f64,
    /// K_s in the cell, Pa.
    ks: f64,
    /// ∫₀^{z_j} K_p dz, J/m².
    p: f64,
    /// K_p in the cell, J/m³.
    kp: f64,
    /// ∫₀^{z_j} P dz, J/m.
    q: f64,
}

/// Number of random Fourier modes of the texture field.
const TEXTURE_MODES: usize = 24;
/// Textured constants never fall below this fraction of the layer's value.
const TEXTURE_FLOOR: f64 = 0.05;
/// Material stored past the critical structure, so the cone never runs off the profile.
const PROFILE_MARGIN_M: f64 = 5e-3;

/// One bone along the drill path. Built anew (its buffers reused) at every episode.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Bone {
    cell_m: f64,
    inv_cell: f64,
    /// `n` cells plus a sentinel that carries the integrals at the end of the profile.
    cells: Vec<Cell>,
    /// Depths along the axis where each layer ends, m: soft tissue (= near-cortex start),
    /// near cortex, medulla, far cortex (the exit), gap (= critical-structure start).
    /// The soft tissue starts at 0.
    bounds: [f64; 5],
    cone_height_m: f64,
    tan2_kappa: f64,
    summary: BoneSummary,
}

/// Integral of clamp((z − a)/(b − a), 0, 1) from −∞ to z (a smeared unit step at
/// zb = (a + b)/2 of width w = b − a); w = 0 gives a sharp step.
fn ramp_antiderivative(z: f64, zb: f64, w: f64) -> f64 {
    let a = zb - 0.5 * w;
    let b = zb + 0.5 * w;
    if z <= a {
        0.0
    } else if z >= b {
        0.5 * w + (z - b)
    } else {
        (z - a) * (z - a) / (2.0 * w)
    }
}

impl Bone {
    /// An empty bone; call [`Bone::generate`] before use.
    pub fn new(bit: &DrillBitParams) -> Self {
        let zero = LayerMaterial {
            ks_pa: 0.0,
            kp_j_per_m3: 0.0,
            texture_rel_std: 0.0,
        };
        Self {
            cell_m: 1.0,
            inv_cell: 1.0,
            cells: Vec::new(),
            bounds: [0.0; 5],
            cone_height_m: bit.cone_height_m(),
            tan2_kappa: bit.tan_kappa().powi(2),
            summary: BoneSummary {
                thickness_m: [0.0; 5],
                soft: zero,
                cortex: zero,
                medulla: zero,
                osteoporosis: 1.0,
                oblique_angle_rad: 0.0,
                endosteal_smear_m: 0.0,
            },
        }
    }

    /// The most cells a bone drawn from `params` can hold (the profile runs to the critical
    /// structure plus a margin): every layer at its longest for the sites `params.site` can
    /// draw, stretched by the steepest oblique entry. What sizes the profile's buffer, for
    /// estimating a session's memory before it is built.
    pub fn max_cells(params: &BoneParams) -> usize {
        let sites: &[Site] = if params.site == Site::Mixed {
            &Site::ALL
        } else {
            std::slice::from_ref(&params.site)
        };
        let longest = sites
            .iter()
            .map(|s| {
                let p = s.preset();
                let critical = params.critical_distance_m.unwrap_or(p.critical_m);
                let t = [
                    p.soft_near_m.1,
                    p.cortex_m.1 * params.osteoporosis.1,
                    p.medulla_m.1,
                    p.cortex_m.1 * params.osteoporosis.1,
                    critical.1,
                ];
                t.iter().sum::<f64>()
            })
            .fold(20e-3 + 10e-3, f64::max); // the default bone: 5 + 10 + 5 mm, critical 10 mm
        let stretch = if params.randomize {
            1.0 / params.oblique_angle_rad.1.cos()
        } else {
            1.0
        };
        ((longest * stretch + PROFILE_MARGIN_M) / params.cell_m).ceil() as usize + 1
    }

    /// Heap bytes of a bone's profile holding `cells` cells.
    pub const fn profile_bytes(cells: usize) -> usize {
        cells * std::mem::size_of::<Cell>()
    }

    /// Draws a bone from `params` (or builds the default bone when `randomize` is false),
    /// using only `rng`: the episode's own stream. Reuses the cell buffer.
    pub fn generate<R: Rng + ?Sized>(
        &mut self,
        params: &BoneParams,
        bit: &DrillBitParams,
        rng: &mut R,
    ) {
        let site = match params.site {
            Site::Mixed if params.randomize => Site::ALL[rng.random_range(0..Site::ALL.len())],
            site => site,
        };
        let preset = site.preset();
        let mat = |m: &MaterialParams, u: f64, phi: f64| LayerMaterial {
            // K_s and K_p of one material are drawn together (one u): a denser bone is
            // harder to push into and to cut (docs/model.md §4).
            ks_pa: m.ks_pa.at(u) * phi,
            kp_j_per_m3: m.kp_j_per_m3.at(u) * phi,
            texture_rel_std: m.texture_rel_std * params.texture_scale,
        };
        // The cortical constants are human; another species' are scaled (docs/model.md §4).
        let species = params.species_factor();
        let cortical = |u: f64, phi: f64| {
            let m = mat(&params.cortical, u, phi);
            LayerMaterial {
                ks_pa: m.ks_pa * species,
                kp_j_per_m3: m.kp_j_per_m3 * species,
                ..m
            }
        };
        let (t, soft, cortex, medulla, phi, alpha, endo_smear);
        if params.randomize {
            // One draw says whether the bone is osteoporotic, one draws its φ.
            let osteoporotic = rng.random::<f64>() < params.osteoporotic_share;
            let u_phi: f64 = rng.random();
            phi = if osteoporotic {
                params.osteoporosis.at(u_phi)
            } else {
                1.0
            };
            alpha = params.oblique_angle_rad.at(rng.random());
            let critical = params.critical_distance_m.unwrap_or(preset.critical_m);
            t = [
                preset.soft_near_m.at(rng.random()),
                preset.cortex_m.at(rng.random()) * phi,
                preset.medulla_m.at(rng.random()),
                preset.cortex_m.at(rng.random()) * phi,
                critical.at(rng.random()),
            ];
            soft = mat(&params.soft, rng.random(), 1.0);
            cortex = cortical(rng.random(), phi);
            let med = if preset.marrow {
                &params.soft
            } else {
                &params.cancellous
            };
            medulla = mat(med, rng.random(), phi);
            endo_smear = params.endosteal_smear_m.at(rng.random());
        } else {
            // The docs/model.md §4 default bone.
            phi = 1.0;
            alpha = 0.0;
            t = [0.0, 5e-3, 10e-3, 5e-3, 10e-3];
            soft = LayerMaterial {
                ks_pa: 0.005e9,
                kp_j_per_m3: 0.002e9,
                texture_rel_std: 0.0,
            };
            // The cortex at the midpoints of the (human, calibrated) cortical intervals.
            cortex = LayerMaterial {
                ks_pa: params.cortical.ks_pa.mid() * species,
                kp_j_per_m3: params.cortical.kp_j_per_m3.mid() * species,
                texture_rel_std: 0.0,
            };
            medulla = LayerMaterial {
                ks_pa: 0.1e9,
                kp_j_per_m3: 0.1e9,
                texture_rel_std: 0.0,
            };
            endo_smear = 0.0;
        }

        // Oblique entry: the drill axis d is tilted by α from the surface normal n (about the
        // bone's y axis). A layer of thickness t along n is t / (d·n) long along d, and a
        // boundary plane meets the lips over D·|d × n| / (d·n) = D·tan α of axial depth.
        let n = Vector3::z_axis();
        let d = Rotation3::from_axis_angle(&Vector3::y_axis(), alpha) * n;
        let cos = d.dot(&n);
        let stretch = 1.0 / cos;
        let oblique_smear = bit.diameter_m * d.cross(&n).norm() / cos;
        let ta: [f64; 5] = t.map(|ti| ti * stretch);

        let mut bounds = [0.0; 5];
        let mut z = 0.0;
        for (b, th) in bounds.iter_mut().zip(ta.iter()) {
            z += th;
            *b = z;
        }
        self.bounds = bounds;

        // Layer values from the start (soft) through the critical structure (soft tissue too).
        let layers = [soft, cortex, medulla, cortex, soft, soft];
        // Smear of each boundary: periosteal boundaries sharp, endosteal ones smeared; the
        // oblique entry smears all of them.
        let smear = [
            oblique_smear,
            endo_smear + oblique_smear,
            endo_smear + oblique_smear,
            oblique_smear,
            oblique_smear,
        ];

        self.cell_m = params.cell_m;
        self.inv_cell = 1.0 / params.cell_m;
        let length = bounds[4] + PROFILE_MARGIN_M;
        let n_cells = (length * self.inv_cell).ceil() as usize;

        // Texture: a stationary Gaussian field with squared-exponential correlation of length
        // ℓ, by random Fourier features: τ(z) = √(2/M) Σ cos(k_j z + φ_j), k_j ~ N(0, 1/ℓ²).
        let mut modes = [(0.0f64, 0.0f64, 1.0f64, 0.0f64); TEXTURE_MODES];
        let any_texture = layers.iter().any(|l| l.texture_rel_std > 0.0);
        if any_texture {
            for m in modes.iter_mut() {
                let k: f64 = rng.sample::<f64, _>(StandardNormal) / params.texture_length_m;
                let phase: f64 = rng.random::<f64>() * 2.0 * PI;
                // (cos, sin) of the phase at the first cell centre, rotated by k·Δz per cell.
                let z0 = 0.5 * self.cell_m;
                let (s, c) = (k * z0 + phase).sin_cos();
                let (ds, dc) = (k * self.cell_m).sin_cos();
                *m = (c, s, dc, ds);
            }
        }
        let tex_norm = (2.0 / TEXTURE_MODES as f64).sqrt();

        self.cells.clear();
        self.cells.reserve(n_cells + 1);
        let (mut s, mut p, mut q) = (0.0, 0.0, 0.0);
        for j in 0..n_cells {
            let z0 = j as f64 * self.cell_m;
            let z1 = z0 + self.cell_m;
            // Cell average of the smeared step profile: K_0 + Σ_b ΔK_b · ⟨ramp_b⟩.
            let (mut ks, mut kp, mut sd) = (
                layers[0].ks_pa,
                layers[0].kp_j_per_m3,
                layers[0].texture_rel_std,
            );
            for b in 0..5 {
                let frac = (ramp_antiderivative(z1, bounds[b], smear[b])
                    - ramp_antiderivative(z0, bounds[b], smear[b]))
                    * self.inv_cell;
                ks += (layers[b + 1].ks_pa - layers[b].ks_pa) * frac;
                kp += (layers[b + 1].kp_j_per_m3 - layers[b].kp_j_per_m3) * frac;
                sd += (layers[b + 1].texture_rel_std - layers[b].texture_rel_std) * frac;
            }
            if any_texture {
                let mut tau = 0.0;
                for m in modes.iter_mut() {
                    tau += m.0;
                    let (c, s_) = (m.0 * m.2 - m.1 * m.3, m.1 * m.2 + m.0 * m.3);
                    m.0 = c;
                    m.1 = s_;
                }
                // One field, two amplitudes: K_p's is `power_texture_ratio` times K_s's, so the
                // torque scatters more than the thrust along a hole (docs/model.md §5).
                let t = sd * tex_norm * tau;
                ks *= (1.0 + t).max(TEXTURE_FLOOR);
                kp *= (1.0 + params.power_texture_ratio * t).max(TEXTURE_FLOOR);
            }
            self.cells.push(Cell { s, ks, p, kp, q });
            let h = self.cell_m;
            q += p * h + 0.5 * kp * h * h;
            s += ks * h;
            p += kp * h;
        }
        let last = *self.cells.last().expect("profile has cells");
        self.cells.push(Cell {
            s,
            ks: last.ks,
            p,
            kp: last.kp,
            q,
        });

        self.summary = BoneSummary {
            thickness_m: ta,
            soft,
            cortex,
            medulla,
            osteoporosis: phi,
            oblique_angle_rad: alpha,
            endosteal_smear_m: endo_smear,
        };
    }

    /// (S, P, Q) at depth z: the running integrals of K_s, K_p and P. Zero in air (z ≤ 0);
    /// past the stored profile the last material continues.
    #[inline]
    fn integrals(&self, z: f64) -> (f64, f64, f64) {
        if z <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let last = self.cells.len() - 1;
        let j = ((z * self.inv_cell) as usize).min(last);
        let c = &self.cells[j];
        let tau = z - j as f64 * self.cell_m;
        (
            c.s + c.ks * tau,
            c.p + c.kp * tau,
            c.q + c.p * tau + 0.5 * c.kp * tau * tau,
        )
    }

    /// Cutting coefficients with the apex at depth `x`: (thrust coefficient N/m, power
    /// coefficient N). Thrust F_t = 2π·v/ω · thrust coefficient; power p = v · power coefficient.
    #[inline]
    pub fn cutting_coefficients(&self, x: f64) -> (f64, f64) {
        let h = self.cone_height_m;
        let a = x - h;
        let (s1, _p1, q1) = self.integrals(x);
        let (s0, p0, q0) = self.integrals(a);
        let thrust = self.tan2_kappa * (s1 - s0);
        let power = 2.0 * PI * self.tan2_kappa * (q1 - q0 - h * p0);
        (thrust.max(0.0), power.max(0.0))
    }

    /// The layer under the apex at depth `x` (boundaries at the middle of any smear).
    pub fn layer_at(&self, x: f64) -> Layer {
        if x < 0.0 {
            return Layer::Air;
        }
        match self.bounds.iter().position(|&b| x < b) {
            Some(0) => Layer::SoftNear,
            Some(1) => Layer::NearCortex,
            Some(2) => Layer::Medulla,
            Some(3) => Layer::FarCortex,
            Some(4) => Layer::SoftFar,
            _ => Layer::Critical,
        }
    }

    /// Depth of the far-cortex exit, m: breakthrough onset when the apex passes it.
    pub fn exit_depth_m(&self) -> f64 {
        self.bounds[3]
    }
    /// Depth at which breakthrough is complete (the full diameter has passed), m.
    pub fn completion_depth_m(&self) -> f64 {
        self.bounds[3] + self.cone_height_m
    }
    /// Depth of the critical structure, m.
    pub fn critical_depth_m(&self) -> f64 {
        self.bounds[4]
    }
    /// Depth where the far cortex begins, m.
    pub fn far_cortex_depth_m(&self) -> f64 {
        self.bounds[2]
    }
    /// Layer boundaries along the axis, m: ends of soft tissue, near cortex, medulla, far cortex, gap.
    pub fn bounds_m(&self) -> [f64; 5] {
        self.bounds
    }
    pub fn cone_height_m(&self) -> f64 {
        self.cone_height_m
    }
    pub fn summary(&self) -> &BoneSummary {
        &self.summary
    }
    /// K_s at depth z (cell value), Pa. For plots and tests.
    pub fn ks_at(&self, z: f64) -> f64 {
        if z <= 0.0 {
            return 0.0;
        }
        let j = ((z * self.inv_cell) as usize).min(self.cells.len() - 1);
        self.cells[j].ks
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::params::PhysicsParams;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The default bone with round cortical constants (K_s 1 GPa, K_p 1.2 J/mm³: its cortex is
    /// the cortical intervals' midpoints), so the integrals below can be checked by hand.
    fn default_bone() -> (Bone, PhysicsParams) {
        let mut cfg = PhysicsParams::default();
        cfg.bone.randomize = false;
        cfg.bone.cortical.ks_pa = Interval(0.9e9, 1.1e9);
        cfg.bone.cortical.kp_j_per_m3 = Interval(1.0e9, 1.4e9);
        let mut bone = Bone::new(&cfg.bit);
        bone.generate(&cfg.bone, &cfg.bit, &mut ChaCha8Rng::seed_from_u64(0));
        (bone, cfg)
    }

    #[test]
    fn uniform_material_gives_eq3_and_full_disc() {
        let (bone, _) = default_bone();
        // Apex at 4 mm, cone from 2.4 to 4 mm: all in the near cortex (0–5 mm).
        let (thrust, power) = bone.cutting_coefficients(4e-3);
        // tan κ · R · K_s = 1 · 1.6e-3 m · 1e9 Pa = 1.6e6 N/m.
        assert!((thrust - 1.6e6).abs() < 1e-6 * 1.6e6, "{thrust}");
        // π R² K_p = π · (1.6e-3)² · 1.2e9 = 9650.97 N.
        let want = PI * 1.6e-3f64.powi(2) * 1.2e9;
        assert!((power - want).abs() < 1e-9 * want, "{power} vs {want}");
    }

    #[test]
    fn air_has_no_force() {
        let (bone, _) = default_bone();
        assert_eq!(bone.cutting_coefficients(-0.1e-3), (0.0, 0.0));
        assert_eq!(bone.cutting_coefficients(0.0), (0.0, 0.0));
    }

    #[test]
    fn entry_ramp_is_linear_in_thrust_quadratic_in_power() {
        let (bone, _) = default_bone();
        // Apex 0.4 mm into the cortex: engaged radius 0.4 mm of 1.6. Thrust ∝ engaged width:
        // tan κ·0.4 mm·K_s = 4e5 N/m; power ∝ engaged area: π (0.4 mm)² K_p.
        let (thrust, power) = bone.cutting_coefficients(0.4e-3);
        assert!((thrust - 4e5).abs() < 1e-6 * 4e5, "{thrust}");
        let want = PI * 0.4e-3f64.powi(2) * 1.2e9;
        assert!((power - want).abs() < 1e-6 * want, "{power}");
    }

    #[test]
    fn layers_and_truth_depths_of_default_bone() {
        let (bone, _) = default_bone();
        assert_eq!(bone.layer_at(-1e-3), Layer::Air);
        assert_eq!(bone.layer_at(1e-3), Layer::NearCortex);
        assert_eq!(bone.layer_at(10e-3), Layer::Medulla);
        assert_eq!(bone.layer_at(17e-3), Layer::FarCortex);
        assert_eq!(bone.layer_at(21e-3), Layer::SoftFar);
        assert_eq!(bone.layer_at(31e-3), Layer::Critical);
        assert!((bone.exit_depth_m() - 20e-3).abs() < 1e-12);
        assert!((bone.completion_depth_m() - 21.6e-3).abs() < 1e-12);
        assert!((bone.critical_depth_m() - 30e-3).abs() < 1e-12);
    }

    #[test]
    fn oblique_entry_stretches_layers_by_one_over_cos() {
        let mut cfg = PhysicsParams::default();
        cfg.bone.oblique_angle_rad = Interval::fixed(0.5);
        cfg.bone.texture_scale = 0.0;
        let mut bone = Bone::new(&cfg.bit);
        bone.generate(&cfg.bone, &cfg.bit, &mut ChaCha8Rng::seed_from_u64(3));
        let s = *bone.summary();
        assert_eq!(s.oblique_angle_rad, 0.5);
        let along: f64 = s.thickness_m[1];
        // Near cortex drawn in 4–6 mm (φ = 1), so along the axis 4/cos 0.5 … 6/cos 0.5.
        assert!(
            along >= 4e-3 / 0.5f64.cos() - 1e-12 && along <= 6e-3 / 0.5f64.cos() + 1e-12,
            "{along}"
        );
    }

    use crate::physics::params::Interval;

    #[test]
    fn texture_scatter_matches_its_std() {
        // The cortex texture has σ = 8 %: over a long uniform stretch the cell values' relative
        // std should be near 0.08 (random-feature field, loose tolerance).
        let mut cfg = PhysicsParams::default();
        cfg.bone.oblique_angle_rad = Interval::fixed(0.0);
        cfg.bone.endosteal_smear_m = Interval::fixed(0.0);
        let mut bone = Bone::new(&cfg.bit);
        let mut rel = Vec::new();
        for seed in 0..20 {
            bone.generate(&cfg.bone, &cfg.bit, &mut ChaCha8Rng::seed_from_u64(seed));
            let k = bone.summary().cortex.ks_pa;
            let end = bone.bounds_m()[1];
            let mut z = 0.1e-3;
            while z < end - 0.1e-3 {
                rel.push(bone.ks_at(z) / k - 1.0);
                z += 0.1e-3;
            }
        }
        let mean = rel.iter().sum::<f64>() / rel.len() as f64;
        let std = (rel.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rel.len() as f64).sqrt();
        assert!(std > 0.05 && std < 0.11, "texture std {std}");
    }
}
