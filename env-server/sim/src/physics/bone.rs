//! The bone along the drill path and the cutting integrals over the drill's lips (docs/model.md §3, §5).
//!
//! A bone is a stack of layers along the drill axis. Its cutting constants K_s(z) and K_p(z)
//! are made per depth cell together with their running integrals, so that the thrust and
//! power integrals over the conical tip are exact and cost O(1) whatever the layering. The
//! cells are made as the drill reaches them, by two cursors (at the apex and a cone height
//! behind it), not stored: an env's bone is 1.6 KB whatever its length.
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
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;
use std::f64::consts::PI;

use crate::checks::{count_at_most, same, Checked};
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
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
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
/// (cos, sin) of each texture mode: its phase at a cell's centre, or its rotation over a cell.
type Modes = [(f64, f64); TEXTURE_MODES];
/// Textured constants never fall below this fraction of the layer's value.
const TEXTURE_FLOOR: f64 = 0.05;
/// Material generated past the critical structure; beyond it the last cell's material
/// continues (the sentinel cell).
const PROFILE_MARGIN_M: f64 = 5e-3;

/// The material of each layer from the start (soft tissue) through the critical structure
/// (soft tissue too), as indices into `Profile::materials`.
const LAYER_MATERIAL: [usize; 6] = [0, 1, 2, 1, 0, 0];

/// Where the generator stands: cell `j`'s constants and running integrals, and the texture
/// modes' (cos, sin) at the centre of cell j + 1 (the next to be made).
///
/// Why a cursor and not a table: a table of the whole profile was ~28 KB per env (700 cells
/// of 40 bytes), and 1024 of them did not stay in L2; the cutting integrals only ever look
/// at two cells (the apex's and the one a cone height behind), which move forward a fraction
/// of a cell per cycle. Two cursors make the same cells in the same order with the same
/// arithmetic as the table did, so every value is bit for bit the table's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Cursor {
    j: usize,
    cell: Cell,
    /// (cos, sin) of each mode at the centre of cell j + 1.
    next: Modes,
}

/// What draws a bone's cells: its layer values, boundaries and smears, and its texture.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Profile {
    cell_m: f64,
    inv_cell: f64,
    /// Cells before the sentinel (the profile runs to the critical structure + margin).
    n_cells: usize,
    /// The bone's materials: soft tissue, cortex (both), medulla. The layers from the start
    /// through the critical structure are [`LAYER_MATERIAL`] of these.
    materials: [LayerMaterial; 3],
    /// Depths along the axis where each layer ends, m: soft tissue (= near-cortex start),
    /// near cortex, medulla, far cortex (the exit), gap (= critical-structure start).
    /// The soft tissue starts at 0.
    bounds: [f64; 5],
    /// Smear width of each boundary, m.
    smear: [f64; 5],
    any_texture: bool,
    power_texture_ratio: f64,
    /// (cos, sin) of each mode's rotation by k·Δz over one cell.
    rotation: Modes,
}

/// The generator's stream where the texture modes were drawn, with what the draws need:
/// replayed when a cursor has to go back (the drill backed out over a cell boundary) to
/// restore the modes' phases at the first cell, which the cursors have rotated away.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct ModesKey {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
    texture_length_m: f64,
}

/// One bone along the drill path. Drawn anew at every episode.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Bone {
    profile: Profile,
    modes_key: ModesKey,
    /// At the apex and a cone height behind it (the two ends of the lips' integral).
    front: Cursor,
    back: Cursor,
    cone_height_m: f64,
    tan2_kappa: f64,
    /// What was drawn besides the profile (its materials are the profile's layers).
    drawn: Drawn,
}

/// The draws of [`BoneSummary`] that the profile does not hold.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Drawn {
    thickness_m: [f64; 5],
    osteoporosis: f64,
    oblique_angle_rad: f64,
    endosteal_smear_m: f64,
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

impl ModesKey {
    /// The texture's modes from the stream at this key: (cos, sin) of each mode's phase at
    /// the first cell's centre, and its rotation over one cell. Draws k_j ~ N(0, 1/ℓ²) and a
    /// phase φ_j ~ U(0, 2π) per mode, in order.
    fn draw<R: Rng + ?Sized>(rng: &mut R, texture_length_m: f64, cell_m: f64) -> (Modes, Modes) {
        let mut at_first = [(1.0, 0.0); TEXTURE_MODES];
        let mut rotation = [(1.0, 0.0); TEXTURE_MODES];
        for (first, rot) in at_first.iter_mut().zip(rotation.iter_mut()) {
            let k: f64 = rng.sample::<f64, _>(StandardNormal) / texture_length_m;
            let phase: f64 = rng.random::<f64>() * 2.0 * PI;
            let z0 = 0.5 * cell_m;
            let (s, c) = (k * z0 + phase).sin_cos();
            let (ds, dc) = (k * cell_m).sin_cos();
            *first = (c, s);
            *rot = (dc, ds);
        }
        (at_first, rotation)
    }

    /// The modes' phases at the first cell's centre, by replaying the draws.
    fn replay(&self, cell_m: f64) -> Modes {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        Self::draw(&mut rng, self.texture_length_m, cell_m).0
    }
}

impl Profile {
    /// Cell `j`'s K_s and K_p with the modes' (cos, sin) at its centre; rotates the modes on
    /// to the next cell's centre.
    fn make(&self, j: usize, modes: &mut Modes) -> (f64, f64) {
        let layers = LAYER_MATERIAL.map(|m| &self.materials[m]);
        let z0 = j as f64 * self.cell_m;
        let z1 = z0 + self.cell_m;
        // Cell average of the smeared step profile: K_0 + Σ_b ΔK_b · ⟨ramp_b⟩.
        let (mut ks, mut kp, mut sd) = (
            layers[0].ks_pa,
            layers[0].kp_j_per_m3,
            layers[0].texture_rel_std,
        );
        for b in 0..5 {
            let frac = (ramp_antiderivative(z1, self.bounds[b], self.smear[b])
                - ramp_antiderivative(z0, self.bounds[b], self.smear[b]))
                * self.inv_cell;
            ks += (layers[b + 1].ks_pa - layers[b].ks_pa) * frac;
            kp += (layers[b + 1].kp_j_per_m3 - layers[b].kp_j_per_m3) * frac;
            sd += (layers[b + 1].texture_rel_std - layers[b].texture_rel_std) * frac;
        }
        if self.any_texture {
            let mut tau = 0.0;
            for (m, &(dc, ds)) in modes.iter_mut().zip(self.rotation.iter()) {
                tau += m.0;
                *m = (m.0 * dc - m.1 * ds, m.1 * dc + m.0 * ds);
            }
            // One field, two amplitudes: K_p's is `power_texture_ratio` times K_s's, so the
            // torque scatters more than the thrust along a hole (docs/model.md §5).
            let t = sd * (2.0 / TEXTURE_MODES as f64).sqrt() * tau;
            ks *= (1.0 + t).max(TEXTURE_FLOOR);
            kp *= (1.0 + self.power_texture_ratio * t).max(TEXTURE_FLOOR);
        }
        (ks, kp)
    }
}

impl Cursor {
    /// The generator at cell 0, from the modes' phases at its centre.
    fn start(profile: &Profile, mut modes: Modes) -> Self {
        let (ks, kp) = profile.make(0, &mut modes);
        Self {
            j: 0,
            cell: Cell {
                s: 0.0,
                ks,
                p: 0.0,
                kp,
                q: 0.0,
            },
            next: modes,
        }
    }

    /// On to cell j + 1: the integrals over cell j added, the next cell made (past the last
    /// cell, the sentinel: the integrals go on with the last cell's material).
    #[inline]
    fn advance(&mut self, profile: &Profile) {
        let h = profile.cell_m;
        let c = self.cell;
        // The table's running sums, term for term: q += p·h + ½·K_p·h²; s += K_s·h; p += K_p·h.
        let q = c.q + (c.p * h + 0.5 * c.kp * h * h);
        let s = c.s + c.ks * h;
        let p = c.p + c.kp * h;
        self.j += 1;
        let (ks, kp) = if self.j < profile.n_cells {
            profile.make(self.j, &mut self.next)
        } else {
            (c.ks, c.kp)
        };
        self.cell = Cell { s, ks, p, kp, q };
    }

    /// To cell `j` (≤ the sentinel): forward from where it is, or from the first cell again.
    #[inline]
    fn seek(&mut self, j: usize, profile: &Profile, key: &ModesKey) {
        // Most cycles stay in their cell (50 µm is 25 cycles at 2 mm/s): the move is kept out
        // of line so that the lookup inlines into the cycle.
        if j != self.j {
            self.seek_other(j, profile, key);
        }
    }

    #[inline(never)]
    fn seek_other(&mut self, j: usize, profile: &Profile, key: &ModesKey) {
        if j < self.j {
            *self = Self::start(profile, key.replay(profile.cell_m));
        }
        while self.j < j {
            self.advance(profile);
        }
    }
}

impl Bone {
    /// An empty bone (soft tissue nowhere, no texture); call [`Bone::generate`] before use.
    pub fn new(bit: &DrillBitParams) -> Self {
        let zero = LayerMaterial {
            ks_pa: 0.0,
            kp_j_per_m3: 0.0,
            texture_rel_std: 0.0,
        };
        let profile = Profile {
            cell_m: 1.0,
            inv_cell: 1.0,
            n_cells: 1,
            materials: [zero; 3],
            bounds: [0.0; 5],
            smear: [0.0; 5],
            any_texture: false,
            power_texture_ratio: 0.0,
            rotation: [(1.0, 0.0); TEXTURE_MODES],
        };
        let cursor = Cursor::start(&profile, [(1.0, 0.0); TEXTURE_MODES]);
        Self {
            profile,
            modes_key: ModesKey {
                seed: [0; 32],
                stream: 0,
                word_pos: 0,
                texture_length_m: 1.0,
            },
            front: cursor.clone(),
            back: cursor,
            cone_height_m: bit.cone_height_m(),
            tan2_kappa: bit.tan_kappa().powi(2),
            drawn: Drawn {
                thickness_m: [0.0; 5],
                osteoporosis: 1.0,
                oblique_angle_rad: 0.0,
                endosteal_smear_m: 0.0,
            },
        }
    }

    /// Draws a bone from `params` (or builds the default bone when `randomize` is false),
    /// using only `rng`: the episode's own stream. No cell is made here: the cursors make
    /// them as the drill reaches them.
    pub fn generate(&mut self, params: &BoneParams, bit: &DrillBitParams, rng: &mut ChaCha8Rng) {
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

        // Layer values from the start (soft) through the critical structure (soft tissue too).
        let materials = [soft, cortex, medulla];
        // Smear of each boundary: periosteal boundaries sharp, endosteal ones smeared; the
        // oblique entry smears all of them.
        let smear = [
            oblique_smear,
            endo_smear + oblique_smear,
            endo_smear + oblique_smear,
            oblique_smear,
            oblique_smear,
        ];

        let cell_m = params.cell_m;
        let inv_cell = 1.0 / cell_m;
        let length = bounds[4] + PROFILE_MARGIN_M;
        let n_cells = ((length * inv_cell).ceil() as usize).max(1);

        // Texture: a stationary Gaussian field with squared-exponential correlation of length
        // ℓ, by random Fourier features: τ(z) = √(2/M) Σ cos(k_j z + φ_j), k_j ~ N(0, 1/ℓ²);
        // each mode's (cos, sin) at the first cell's centre, rotated by k·Δz per cell.
        let any_texture = materials.iter().any(|l| l.texture_rel_std > 0.0);
        self.modes_key = ModesKey {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
            texture_length_m: params.texture_length_m,
        };
        let (at_first, rotation) = if any_texture {
            ModesKey::draw(rng, params.texture_length_m, cell_m)
        } else {
            ([(1.0, 0.0); TEXTURE_MODES], [(1.0, 0.0); TEXTURE_MODES])
        };
        self.profile = Profile {
            cell_m,
            inv_cell,
            n_cells,
            materials,
            bounds,
            smear,
            any_texture,
            power_texture_ratio: params.power_texture_ratio,
            rotation,
        };
        self.front = Cursor::start(&self.profile, at_first);
        self.back = self.front.clone();
        self.drawn = Drawn {
            thickness_m: ta,
            osteoporosis: phi,
            oblique_angle_rad: alpha,
            endosteal_smear_m: endo_smear,
        };
    }

    /// Loads a restored bone (one from a snapshot) against `start`, the bone this episode's
    /// stream draws ([`Bone::generate`]): everything but where the two cursors stand must be
    /// `start`'s, and each cursor must stand inside the bone and no deeper than its end of the
    /// lips with the apex at `x` (the cursors only go forward, as the apex does). The cursors
    /// are then made again at their cells from `start`'s first cell, which costs what the
    /// drill's way there did, and must be the ones the state holds.
    pub fn adopt(&mut self, start: &Bone, x: f64) -> Checked {
        same("profile", &self.profile, &start.profile)?;
        same("modes_key", &self.modes_key, &start.modes_key)?;
        same("cone_height_m", &self.cone_height_m, &start.cone_height_m)?;
        same("tan2_kappa", &self.tan2_kappa, &start.tan2_kappa)?;
        same("drawn", &self.drawn, &start.drawn)?;
        let p = &start.profile;
        let cell = |z: f64| {
            if z <= 0.0 {
                0
            } else {
                ((z * p.inv_cell) as usize).min(p.n_cells)
            }
        };
        let (front, back) = (self.front.clone(), self.back.clone());
        count_at_most(
            "front.j",
            front.j as u64,
            cell(x) as u64,
            "the cell of the apex",
        )?;
        count_at_most(
            "back.j",
            back.j as u64,
            cell(x - start.cone_height_m) as u64,
            "the cell a cone height behind the apex",
        )?;
        // The back cursor on the way to the front one (a cone height behind it).
        let mut made = start.clone();
        made.back.seek(back.j, &made.profile, &made.modes_key);
        made.front = made.back.clone();
        made.front.seek(front.j, &made.profile, &made.modes_key);
        same("front", &front, &made.front)?;
        same("back", &back, &made.back)?;
        *self = made;
        Ok(())
    }

    /// (S, P, Q) at depth z: the running integrals of K_s, K_p and P, from `cursor` moved to
    /// z's cell. Zero in air (z ≤ 0); past the profile the last material continues.
    #[inline]
    fn integrals(&mut self, back: bool, z: f64) -> (f64, f64, f64) {
        if z <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let p = &self.profile;
        let j = ((z * p.inv_cell) as usize).min(p.n_cells);
        let cursor = if back {
            &mut self.back
        } else {
            &mut self.front
        };
        cursor.seek(j, p, &self.modes_key);
        let c = &cursor.cell;
        let tau = z - j as f64 * p.cell_m;
        (
            c.s + c.ks * tau,
            c.p + c.kp * tau,
            c.q + c.p * tau + 0.5 * c.kp * tau * tau,
        )
    }

    /// Cutting coefficients with the apex at depth `x`: (thrust coefficient N/m, power
    /// coefficient N). Thrust F_t = 2π·v/ω · thrust coefficient; power p = v · power coefficient.
    /// `&mut`: the two cursors move to x's cell and x − h's.
    #[inline]
    pub fn cutting_coefficients(&mut self, x: f64) -> (f64, f64) {
        let h = self.cone_height_m;
        let a = x - h;
        let (s1, _p1, q1) = self.integrals(false, x);
        let (s0, p0, q0) = self.integrals(true, a);
        let thrust = self.tan2_kappa * (s1 - s0);
        let power = 2.0 * PI * self.tan2_kappa * (q1 - q0 - h * p0);
        (thrust.max(0.0), power.max(0.0))
    }

    /// The layer under the apex at depth `x` (boundaries at the middle of any smear).
    pub fn layer_at(&self, x: f64) -> Layer {
        if x < 0.0 {
            return Layer::Air;
        }
        match self.profile.bounds.iter().position(|&b| x < b) {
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
        self.profile.bounds[3]
    }
    /// Depth at which breakthrough is complete (the full diameter has passed), m.
    pub fn completion_depth_m(&self) -> f64 {
        self.profile.bounds[3] + self.cone_height_m
    }
    /// Depth of the critical structure, m.
    pub fn critical_depth_m(&self) -> f64 {
        self.profile.bounds[4]
    }
    /// Depth where the far cortex begins, m.
    pub fn far_cortex_depth_m(&self) -> f64 {
        self.profile.bounds[2]
    }
    /// Layer boundaries along the axis, m: ends of soft tissue, near cortex, medulla, far cortex, gap.
    pub fn bounds_m(&self) -> [f64; 5] {
        self.profile.bounds
    }
    pub fn cone_height_m(&self) -> f64 {
        self.cone_height_m
    }
    pub fn summary(&self) -> BoneSummary {
        let d = &self.drawn;
        let [soft, cortex, medulla] = self.profile.materials;
        BoneSummary {
            thickness_m: d.thickness_m,
            soft,
            cortex,
            medulla,
            osteoporosis: d.osteoporosis,
            oblique_angle_rad: d.oblique_angle_rad,
            endosteal_smear_m: d.endosteal_smear_m,
        }
    }
    /// K_s at depth z (cell value), Pa. For plots and tests: walks a cursor from the first
    /// cell, O(cells).
    pub fn ks_at(&self, z: f64) -> f64 {
        if z <= 0.0 {
            return 0.0;
        }
        let p = &self.profile;
        let j = ((z * p.inv_cell) as usize).min(p.n_cells);
        let mut cursor = Cursor::start(p, self.modes_key.replay(p.cell_m));
        cursor.seek(j, p, &self.modes_key);
        cursor.cell.ks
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
        let (mut bone, _) = default_bone();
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
        let (mut bone, _) = default_bone();
        assert_eq!(bone.cutting_coefficients(-0.1e-3), (0.0, 0.0));
        assert_eq!(bone.cutting_coefficients(0.0), (0.0, 0.0));
    }

    #[test]
    fn entry_ramp_is_linear_in_thrust_quadratic_in_power() {
        let (mut bone, _) = default_bone();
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
        let s = bone.summary();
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

    #[test]
    fn the_cursors_give_the_same_bits_whichever_way_the_drill_came() {
        // A textured, smeared, oblique bone; the apex goes forward, backs out over several
        // cells (the cursors start again from the first cell) and forward again. At every
        // depth the coefficients are those of a fresh bone taken straight there.
        let mut cfg = PhysicsParams::default();
        cfg.bone.site = crate::physics::params::Site::Mixed;
        let mut bone = Bone::new(&cfg.bit);
        bone.generate(&cfg.bone, &cfg.bit, &mut ChaCha8Rng::seed_from_u64(11));
        let path = (0..400)
            .map(|k| k as f64 * 0.03e-3)
            .chain((0..200).map(|k| 12e-3 - k as f64 * 0.02e-3))
            .chain((0..300).map(|k| 8e-3 + k as f64 * 0.07e-3));
        let mut last = (0.0, 0.0);
        for x in path {
            let mut fresh = bone.clone();
            fresh.front =
                Cursor::start(&fresh.profile, fresh.modes_key.replay(fresh.profile.cell_m));
            fresh.back = fresh.front.clone();
            let (t, p) = bone.cutting_coefficients(x);
            let (tf, pf) = fresh.cutting_coefficients(x);
            assert_eq!(
                (t.to_bits(), p.to_bits()),
                (tf.to_bits(), pf.to_bits()),
                "at {x}"
            );
            last = (t, p);
        }
        // The path ends in the medulla or beyond, where something is cut.
        assert!(last.0 > 0.0 && last.1 > 0.0, "{last:?}");
    }
}
