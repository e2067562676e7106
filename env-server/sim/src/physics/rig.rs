//! The haptic drill rig: slave motor and velocity controller, master trigger, haptic law,
//! cutting, feed, sensors and bone temperature, integrated together (docs/model.md §1–4).
//!
//! [`Rig::step_cycle`] advances one haptic cycle T: the inner loop integrates the motor,
//! controller, trigger and feed every `dt`; once per cycle the cutting coefficients are read
//! from the bone at the apex (the paper's MRR = MR/T), the sensors are sampled, the haptic
//! torque Tm is computed for the next cycle, and the bone temperature is advanced.

use nalgebra::{Matrix2, Matrix3, Vector2};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::Serialize;
use std::f64::consts::PI;
use std::sync::{Arc, LazyLock};

use crate::checks::{same, within, Checked};
use crate::physics::bone::Bone;
use crate::physics::params::{
    CuttingParams, FeedMode, MasterMode, PhysicsParams, SensorChannel, TorqueSensing,
    VelocityController,
};

/// Below this speed the cutting formulas use this value instead of ω, rad/s: F_t and M_r
/// divide by ω, and at ω → 0 with v > 0 the force grows without bound (docs/model.md §3). The
/// feed limit (feed-rate mode) or the hand model (thrust mode) then bounds v, so the floor
/// only keeps the arithmetic finite.
pub const OMEGA_FLOOR_RAD_S: f64 = 1e-3;

/// Temperature below which no CEM43 dose accumulates, °C.
pub const CEM43_FLOOR_C: f64 = 39.0;

/// What drives the rig during one haptic cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct RigInput {
    /// Position mode: the imposed trigger angle θm, rad. Torque mode: the finger torque τ_h, N·m.
    pub trigger: f64,
    /// Feed-rate mode: commanded feed speed, m/s (≥ 0). Thrust mode: hand force F_h, N.
    pub feed: f64,
    /// An extra external load torque on the drill shaft, N·m (the paper's §IV(ii) scenario).
    pub load_torque_nm: f64,
}

/// Everything known at the end of one haptic cycle: truth and sensor readings. SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct CycleSample {
    /// Simulated time at the end of the cycle, s.
    pub t_s: f64,
    /// Trigger angle θm, rad.
    pub theta_m_rad: f64,
    /// Speed reference K1·θm, rad/s.
    pub omega_ref_rad_s: f64,
    /// True slave speed ω_s, rad/s.
    pub omega_s_rad_s: f64,
    /// Measured slave speed (encoder reading), rad/s.
    pub omega_meas_rad_s: f64,
    /// Motor current (after the limit), A.
    pub current_a: f64,
    /// External torque T_ext used in the haptic law (sensed or observed), N·m.
    pub t_ext_nm: f64,
    /// Haptic torque Tm = K_torque·T_ext + K_velocity·ω_meas applied to the trigger next cycle, N·m.
    pub t_m_nm: f64,
    /// True thrust F_t, N.
    pub thrust_n: f64,
    /// True cutting torque M_r, N·m (plus any extra load torque).
    pub torque_nm: f64,
    /// Tangential cutting force F_c = 2·M_r/D (paper eq. 7), N. Reported, not integrated.
    pub cutting_force_n: f64,
    /// Cutting power p, W.
    pub power_w: f64,
    /// Material removal rate, m³/s.
    pub mrr_m3_s: f64,
    /// Feed speed v, m/s.
    pub feed_rate_m_s: f64,
    /// Apex depth x, m (0 at the first material).
    pub depth_m: f64,
    /// Lumped bone temperature, °C.
    pub temperature_c: f64,
    /// Time spent at or above the necrosis threshold, s.
    pub time_above_threshold_s: f64,
    /// CEM43 thermal dose, equivalent minutes at 43 °C.
    pub cem43_min: f64,
    /// Layer under the apex.
    pub layer: u8,
    /// Sensor readings (noise, then the range's saturation).
    pub thrust_meas_n: f64,
    pub torque_meas_nm: f64,
    pub current_meas_a: f64,
    pub position_meas_m: f64,
}

/// The rig's constants, derived once from the [`PhysicsParams`] (so the hot loop does no lookups).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Consts {
    substeps: usize,
    dt: f64,
    period: f64,
    kt: f64,
    inv_kt: f64,
    inv_j: f64,
    jn: f64,
    b: f64,
    t_static: f64,
    t_coulomb: f64,
    i_max: f64,
    controller: VelocityController,
    kv: f64,
    ki: f64,
    g_jn: f64,
    dob_alpha: f64,
    obs_coulomb: f64,
    obs_viscous: f64,
    k1: f64,
    master_mode: MasterMode,
    master_ad: Matrix2<f64>,
    master_bd: Vector2<f64>,
    theta_max: f64,
    k_torque: f64,
    k_velocity: f64,
    sensing: TorqueSensing,
    feed_mode: FeedMode,
    thrust_limit: f64,
    radius: f64,
    tan_kappa: f64,
    cutting: CuttingParams,
    /// The drill's wear on K_s and K_p (`bit.wear`), 1.
    wear_thrust: f64,
    wear_power: f64,
    sensors: [SensorChannel; 5],
    noise_scale: f64,
    theta0: f64,
    eta: f64,
    inv_g: f64,
    thermal_decay: f64,
    period_over_c: f64,
    threshold_c: f64,
}

/// The drill rig's state. One per environment.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Rig {
    /// Shared by the rigs of one batch; not in a snapshot (a restored rig takes its batch's, [`Rig::adopt`]).
    #[serde(skip, default = "Consts::placeholder")]
    c: Arc<Consts>,
    start_depth_m: f64,
    t_s: f64,
    omega: f64,
    dob_y: f64,
    pi_integral: f64,
    master: Vector2<f64>,
    x: f64,
    v: f64,
    temp_c: f64,
    time_above_s: f64,
    cem43_min: f64,
    /// Speed-sensor noise held over the cycle, rad/s.
    speed_noise: f64,
    /// Haptic torque held over the cycle, N·m.
    t_m: f64,
    /// Thrust mode: hand + drill mass, kg, and arm damping, N·s/m.
    hand_mass_kg: f64,
    hand_damping: f64,
    last: CycleSample,
}

/// What one rig's inner loop hands to the end of its cycle ([`Rig::finish_cycle`]). SI units.
#[derive(Debug, Clone, Copy)]
struct CycleEnd {
    /// The extra load torque of the cycle's input, N·m.
    load_nm: f64,
    /// 2π × the thrust coefficient (N/m) and the power coefficient (N) of the cycle's start.
    two_pi_thrust: f64,
    power_coeff: f64,
    /// Heat cut into the bone over the cycle, J.
    heat_j: f64,
    /// Motor current and speed reference of the cycle's last inner step, A and rad/s.
    current_a: f64,
    omega_ref_rad_s: f64,
}

/// Highest bone temperature a restored state may hold, °C: bone chars near it, far past the
/// necrosis threshold, and a cycle's dose 2^(Θ − 43)·T stays far inside what the rewards'
/// float32 holds.
pub const MAX_TEMPERATURE_C: f64 = 200.0;

/// A standard normal draw is under this many standard deviations (rand_distr's ziggurat
/// tops out near 14 from 52 random bits): the bound on a restored noise value.
const NOISE_SIGMAS: f64 = 20.0;

/// What a restored rig is checked against ([`Rig::adopt`]).
#[derive(Debug)]
pub struct Reach<'a> {
    /// The episode's bone (its layers and critical structure).
    pub bone: &'a Bone,
    /// Haptic cycles since the episode's start.
    pub cycles: u64,
    /// The largest feed input of the episode: the feed speed, m/s (feed-rate mode), or the
    /// hand's push, N (thrust mode).
    pub max_feed: f64,
    /// Decision period, s.
    pub decision_s: f64,
}

/// Sensor channel indices into `Consts::sensors`.
const THRUST: usize = 0;
const TORQUE: usize = 1;
const SPEED: usize = 2;
const CURRENT: usize = 3;
const POSITION: usize = 4;

impl Consts {
    /// Derived from validated `physics`.
    fn new(physics: &PhysicsParams) -> Self {
        let s = &physics.slave;
        let m = &physics.master;
        let dt = physics.timing.dt_s;
        // Exact zero-order-hold discretisation of the trigger between its stops:
        // d/dt [θ, θ̇] = A [θ, θ̇] + B u with A = [[0, 1], [−k/J, −b/J]], B = [0, 1/J],
        // from the exponential of the augmented matrix [[A, B], [0, 0]]·dt.
        let aug = Matrix3::new(
            0.0,
            1.0,
            0.0,
            -m.return_spring_nm_per_rad / m.inertia_kg_m2,
            -m.damping_nm_s_per_rad / m.inertia_kg_m2,
            1.0 / m.inertia_kg_m2,
            0.0,
            0.0,
            0.0,
        ) * dt;
        let e = aug.exp();
        let th = &physics.thermal;
        let g = th.total_conductance_w_per_k();
        let sn = &physics.sensors;
        let (wear_thrust, wear_power) = physics.bit.wear_factors();
        Consts {
            substeps: physics.timing.substeps(),
            dt,
            period: physics.timing.haptic_period_s,
            kt: s.torque_constant_nm_per_a,
            inv_kt: 1.0 / s.torque_constant_nm_per_a,
            inv_j: 1.0 / s.inertia_kg_m2,
            jn: s.nominal_inertia_kg_m2,
            b: s.viscous_nm_s_per_rad,
            t_static: s.static_friction_nm,
            t_coulomb: s.coulomb_friction_nm,
            i_max: s.current_limit_a,
            controller: s.controller,
            kv: s.velocity_gain_rad_s,
            ki: s.integral_gain_per_s2,
            g_jn: s.observer_cutoff_rad_s * s.nominal_inertia_kg_m2,
            // Exact discretisation of the observer's first-order low-pass g/(s + g).
            dob_alpha: 1.0 - (-s.observer_cutoff_rad_s * dt).exp(),
            obs_coulomb: s.observer_coulomb_nm,
            obs_viscous: s.observer_viscous_nm_s_per_rad,
            k1: s.speed_ref_gain,
            master_mode: m.mode,
            master_ad: e.fixed_view::<2, 2>(0, 0).into_owned(),
            master_bd: e.fixed_view::<2, 1>(0, 2).into_owned(),
            theta_max: m.theta_max_rad,
            k_torque: physics.haptic.k_torque,
            k_velocity: physics.haptic.k_velocity_nm_s_per_rad,
            sensing: physics.haptic.sensing,
            feed_mode: physics.feed.mode,
            thrust_limit: physics.feed.thrust_limit_n,
            radius: physics.bit.radius_m(),
            tan_kappa: physics.bit.tan_kappa(),
            cutting: physics.cutting,
            wear_thrust,
            wear_power,
            sensors: [
                sn.thrust_n,
                sn.torque_nm,
                sn.speed_rad_s,
                sn.current_a,
                sn.position_m,
            ],
            noise_scale: sn.noise_scale,
            theta0: th.baseline_c,
            eta: th.heat_fraction,
            inv_g: if g > 0.0 { 1.0 / g } else { 0.0 },
            thermal_decay: (-g * physics.timing.haptic_period_s / th.capacity_j_per_k).exp(),
            period_over_c: physics.timing.haptic_period_s / th.capacity_j_per_k,
            threshold_c: th.necrosis_threshold_c,
        }
    }

    /// What a deserialised rig holds until its constants are rebuilt or shared: the default
    /// physics' (built once).
    fn placeholder() -> Arc<Self> {
        static DEFAULT: LazyLock<Arc<Consts>> =
            LazyLock::new(|| Arc::new(Consts::new(&PhysicsParams::default())));
        Arc::clone(&DEFAULT)
    }
}

impl Rig {
    /// A rig at rest with the apex at `feed.start_depth_m`. `physics` must be validated.
    pub fn new(physics: &PhysicsParams) -> Self {
        let mut rig = Self {
            c: Arc::new(Consts::new(physics)),
            start_depth_m: physics.feed.start_depth_m,
            t_s: 0.0,
            omega: 0.0,
            dob_y: 0.0,
            pi_integral: 0.0,
            master: Vector2::zeros(),
            x: 0.0,
            v: 0.0,
            temp_c: 0.0,
            time_above_s: 0.0,
            cem43_min: 0.0,
            speed_noise: 0.0,
            t_m: 0.0,
            hand_mass_kg: physics.hand.mass_kg.mid(),
            hand_damping: physics.hand.arm_damping_n_s_per_m.mid(),
            last: CycleSample::default(),
        };
        rig.reset();
        rig
    }

    /// Loads a restored rig (one from a snapshot) against `start`, the rig as this episode
    /// starts (this session's physics, the episode's hand): its constants and hand are
    /// `start`'s, and its state must be one the physics can reach in `reach.cycles` haptic
    /// cycles of the episode. After no cycle it must be `start` itself.
    ///
    /// The bounds, each what the integration guarantees (docs/model.md §1–4):
    /// - the time is the cycles' (to half a cycle);
    /// - the apex has not moved back (the feed is never negative) nor past the critical
    ///   structure by more than one decision period's travel (an episode ends there);
    /// - the feed speed is under the feed's limit (feed-rate mode) or what the hand's largest
    ///   push gains over the distance fed (thrust mode: m·v² ≤ 2·F·Δx);
    /// - the shaft speed under what the largest motor torque gains over the episode's time,
    ///   and the observer, the integrator, the trigger and the noise within what follows;
    /// - the bone between its baseline and [`MAX_TEMPERATURE_C`], the dose and the time above
    ///   the threshold not negative (nor that time longer than the episode's);
    /// - the last sample the rig's own state, its readings inside the sensors' ranges.
    pub fn adopt(&mut self, start: &Rig, reach: &Reach<'_>) -> Checked {
        same("start_depth_m", &self.start_depth_m, &start.start_depth_m)?;
        same("hand_mass_kg", &self.hand_mass_kg, &start.hand_mass_kg)?;
        same("hand_damping", &self.hand_damping, &start.hand_damping)?;
        self.c = Arc::clone(&start.c);
        if reach.cycles == 0 {
            return same("", &*self, start).map_err(|e| format!("{e} (no cycle yet)"));
        }
        let c = &*start.c;
        let slack = |bound: f64| bound * (1.0 + 1e-6) + 1e-12;
        let n = reach.cycles as f64;
        within("t_s", self.t_s, (n - 0.5) * c.period, (n + 0.5) * c.period)?;
        let critical = reach.bone.critical_depth_m();
        let start_x = self.start_depth_m;
        let push = reach.max_feed;
        // The travel of one decision period beyond the critical structure, and the speed at
        // depth x.
        let (deepest, fastest): (f64, Box<dyn Fn(f64) -> f64>) = match c.feed_mode {
            FeedMode::FeedRate => (critical + push * reach.decision_s, Box::new(move |_| push)),
            FeedMode::Thrust => {
                // v² ≤ 2a·(x − x₀) with a = F/m; over a period T from x_c (< the critical
                // depth), x − x₀ ≤ D with √D = (T√(2a) + √(2aT² + 4(x_c − x₀))) / 2.
                let a = push / self.hand_mass_kg;
                let t = reach.decision_s;
                let root = 0.5
                    * (t * (2.0 * a).sqrt()
                        + (2.0 * a * t * t + 4.0 * (critical - start_x).max(0.0)).sqrt());
                (
                    start_x + root * root,
                    Box::new(move |x: f64| (2.0 * a * (x - start_x).max(0.0)).sqrt()),
                )
            }
        };
        within("x", self.x, start_x, slack(deepest))?;
        within("v", self.v, 0.0, slack(fastest(self.x)))?;
        let torque_max = c.kt * c.i_max;
        let omega_max = slack(torque_max * c.inv_j * (self.t_s + c.period));
        within("omega", self.omega, -omega_max, omega_max)?;
        let noise_max = NOISE_SIGMAS * c.sensors[SPEED].noise_std * c.noise_scale;
        within("speed_noise", self.speed_noise, -noise_max, noise_max)?;
        let y_max = slack(torque_max + c.g_jn * (omega_max + noise_max));
        within("dob_y", self.dob_y, -y_max, y_max)?;
        let err_max = c.k1 * c.theta_max + omega_max + noise_max;
        let integral_max = slack((self.t_s + c.period) * err_max);
        within("pi_integral", self.pi_integral, -integral_max, integral_max)?;
        within("master[0]", self.master.x, 0.0, c.theta_max)?;
        if c.master_mode == MasterMode::Position {
            within("master[1]", self.master.y, 0.0, 0.0)?;
        }
        within("temp_c", self.temp_c, c.theta0, MAX_TEMPERATURE_C)?;
        within(
            "time_above_s",
            self.time_above_s,
            0.0,
            slack(self.t_s + c.period),
        )?;
        within("cem43_min", self.cem43_min, 0.0, f64::INFINITY)?;
        // The last sample: the rig's own state, recomputed where it is a function of it.
        let s = &self.last;
        let omega_meas =
            (self.omega + self.speed_noise).clamp(c.sensors[SPEED].min, c.sensors[SPEED].max);
        let t_ext = match c.sensing {
            TorqueSensing::Sensor => s.torque_meas_nm,
            TorqueSensing::Observer => {
                let t_hat = self.dob_y - c.g_jn * omega_meas;
                t_hat - c.obs_coulomb * sign0(omega_meas) - c.obs_viscous * omega_meas
            }
        };
        let engaged_r = (self.x.max(0.0) * c.tan_kappa).min(c.radius);
        let own = [
            ("t_s", s.t_s, self.t_s),
            ("theta_m_rad", s.theta_m_rad, self.master.x),
            ("omega_ref_rad_s", s.omega_ref_rad_s, c.k1 * self.master.x),
            ("omega_s_rad_s", s.omega_s_rad_s, self.omega),
            ("omega_meas_rad_s", s.omega_meas_rad_s, omega_meas),
            ("t_ext_nm", s.t_ext_nm, t_ext),
            (
                "t_m_nm",
                s.t_m_nm,
                c.k_torque * t_ext + c.k_velocity * omega_meas,
            ),
            (
                "mrr_m3_s",
                s.mrr_m3_s,
                self.v.max(0.0) * PI * engaged_r * engaged_r,
            ),
            ("feed_rate_m_s", s.feed_rate_m_s, self.v),
            ("depth_m", s.depth_m, self.x),
            ("temperature_c", s.temperature_c, self.temp_c),
            (
                "time_above_threshold_s",
                s.time_above_threshold_s,
                self.time_above_s,
            ),
            ("cem43_min", s.cem43_min, self.cem43_min),
        ];
        // (The paths are made only for a message.)
        if let Some((name, got, want)) = own.into_iter().find(|(_, g, w)| g != w) {
            return same(&format!("last.{name}"), &got, &want);
        }
        same("t_m", &self.t_m, &s.t_m_nm)?;
        same("last.layer", &s.layer, &(reach.bone.layer_at(self.x) as u8))?;
        let current_max = slack(c.i_max);
        within("last.current_a", s.current_a, -current_max, current_max)?;
        for (name, v) in [
            ("thrust_n", s.thrust_n),
            ("cutting_force_n", s.cutting_force_n),
            ("power_w", s.power_w),
        ] {
            if !(0.0..=f64::INFINITY).contains(&v) {
                return within(&format!("last.{name}"), v, 0.0, f64::INFINITY);
            }
        }
        for (name, v, ch) in [
            ("thrust_meas_n", s.thrust_meas_n, THRUST),
            ("torque_meas_nm", s.torque_meas_nm, TORQUE),
            ("current_meas_a", s.current_meas_a, CURRENT),
            ("position_meas_m", s.position_meas_m, POSITION),
        ] {
            let ch = &c.sensors[ch];
            if !(ch.min..=ch.max).contains(&v) {
                return within(&format!("last.{name}"), v, ch.min, ch.max);
            }
        }
        Ok(())
    }

    /// Back to rest at the start position, baseline temperature, zero dose.
    pub fn reset(&mut self) {
        self.t_s = 0.0;
        self.omega = 0.0;
        self.dob_y = 0.0;
        self.pi_integral = 0.0;
        self.master = Vector2::zeros();
        self.x = self.start_depth_m;
        self.v = 0.0;
        self.temp_c = self.c.theta0;
        self.time_above_s = 0.0;
        self.cem43_min = 0.0;
        self.speed_noise = 0.0;
        self.t_m = 0.0;
        self.last = CycleSample {
            depth_m: self.x,
            position_meas_m: self.x,
            temperature_c: self.temp_c,
            ..CycleSample::default()
        };
    }

    /// Sets the hand that pushes in thrust mode: mass m_h, kg, and arm damping b_h, N·s/m.
    /// Default: the midpoints of `hand.mass_kg` and `hand.arm_damping_n_s_per_m`.
    pub fn set_hand(&mut self, mass_kg: f64, damping_n_s_per_m: f64) {
        self.hand_mass_kg = mass_kg;
        self.hand_damping = damping_n_s_per_m;
    }

    /// The sample of the last completed cycle (or of the rest state after a reset).
    pub fn last(&self) -> &CycleSample {
        &self.last
    }

    /// Haptic cycle period T, s.
    pub fn period_s(&self) -> f64 {
        self.c.period
    }

    /// Advances one haptic cycle and returns its sample.
    pub fn step_cycle<R: Rng + ?Sized>(
        &mut self,
        bone: &mut Bone,
        input: &RigInput,
        rng: &mut R,
    ) -> &CycleSample {
        Self::step_cycles([(&mut *self, bone, input, rng)]);
        &self.last
    }

    /// Advances one haptic cycle of `L` rigs together, each with its own bone, input and
    /// noise source; each rig's sample is then in [`Rig::last`].
    ///
    /// Why together: one rig's inner loop is a single serial chain (ω → 1/ω → M_r → ω), so a
    /// core waits on each operation's latency. The loop below runs `L` independent chains
    /// interleaved, in structure-of-arrays form, so that their operations overlap (and the
    /// compiler may vectorise them). Each rig's arithmetic is the same operations in the same
    /// order as for one rig alone, so the result is bit for bit that of `L` calls of
    /// [`Rig::step_cycle`] (tested). The rigs must share their physics (the rigs of one batch
    /// do: a task builds every env from the same [`PhysicsParams`]); the first one's is used.
    pub fn step_cycles<const L: usize, R: Rng + ?Sized>(
        mut lanes: [(&mut Rig, &mut Bone, &RigInput, &mut R); L],
    ) {
        let z = [0.0f64; L];
        // Per rig, fixed over the cycle.
        let (mut two_pi_thrust, mut power_coeff, mut stall_per_omega) = (z, z, z);
        let (mut feed, mut trigger, mut noise_w, mut t_m, mut mass, mut damping) =
            (z, z, z, z, z, z);
        let (mut coulomb_and_load, mut static_and_load) = (z, z);
        // Per rig, the state of the inner loop, in locals: the omega recurrence is the critical
        // path, and keeping it out of the structs avoids a store/load per step on it.
        let (mut omega, mut v, mut x, mut y, mut integral) = (z, z, z, z, z);
        let mut master = [Vector2::zeros(); L];
        for l in 0..L {
            let (rig, bone, input, _) = &mut lanes[l];
            let c = &rig.c;
            // Cutting coefficients from the material under the lips at the start of the cycle,
            // with the energies at the chip the lips cut then (the size effect and the strain
            // rate, docs/model.md §3): K(f, ω) from the feed per revolution f = 2π·v/ω and the
            // speed ω at the cycle's start, held over the cycle as the material is. Holding it
            // keeps the cut linear in v within a cycle, so the thrust mode's implicit step stays
            // exact; the lag is one haptic period, and at a steady feed f is the cycle's own.
            let (thrust_coeff, power) = bone.cutting_coefficients(rig.x);
            let f_rev = 2.0 * PI * rig.v.max(0.0) / rig.omega.max(OMEGA_FLOOR_RAD_S);
            let (size_thrust, size_power) = c.cutting.factors(f_rev, rig.omega);
            two_pi_thrust[l] = 2.0 * PI * thrust_coeff * size_thrust * c.wear_thrust;
            power_coeff[l] = power * size_power * c.wear_power;
            // Feed-rate mode stall: F_t = 2π·Cs·v/ω ≤ F_max  ⇔  v ≤ F_max·ω / (2π·Cs).
            stall_per_omega[l] = if two_pi_thrust[l] > 0.0 {
                c.thrust_limit / two_pi_thrust[l]
            } else {
                f64::INFINITY
            };
            (feed[l], trigger[l], noise_w[l], t_m[l]) =
                (input.feed, input.trigger, rig.speed_noise, rig.t_m);
            (mass[l], damping[l]) = (rig.hand_mass_kg, rig.hand_damping);
            coulomb_and_load[l] = c.t_coulomb + input.load_torque_nm;
            static_and_load[l] = c.t_static + input.load_torque_nm;
            (omega[l], v[l], x[l], y[l], integral[l]) =
                (rig.omega, rig.v, rig.x, rig.dob_y, rig.pi_integral);
            // Position mode: the trigger is imposed, once per cycle.
            master[l] = if c.master_mode == MasterMode::Position {
                Vector2::new(input.trigger.clamp(0.0, c.theta_max), 0.0)
            } else {
                rig.master
            };
        }
        let c = &lanes[0].0.c;
        debug_assert!(lanes.iter().all(|(r, ..)| r.c.substeps == c.substeps
            && r.c.dt == c.dt
            && r.c.controller == c.controller));
        let (mut heat_j, mut current, mut omega_ref) = (z, z, z);
        let (mut omega_meas, mut err, mut motor_torque, mut inv_w) = (z, z, z, z);

        let dt_inv_j = c.dt * c.inv_j;
        let jn_kv = c.jn * c.kv;
        let torque_max = c.kt * c.i_max;
        for _ in 0..c.substeps {
            // Master trigger (position mode: imposed above, once per cycle).
            if c.master_mode == MasterMode::Torque {
                for l in 0..L {
                    let m = c.master_ad * master[l] + c.master_bd * (trigger[l] - t_m[l]);
                    // Mechanical stops: the trigger stops dead against them.
                    master[l] = if m.x < 0.0 {
                        Vector2::new(0.0, m.y.max(0.0))
                    } else if m.x > c.theta_max {
                        Vector2::new(c.theta_max, m.y.min(0.0))
                    } else {
                        m
                    };
                }
            }
            // Velocity controller on the measured speed.
            for l in 0..L {
                omega_ref[l] = c.k1 * master[l].x;
                omega_meas[l] = omega[l] + noise_w[l];
                err[l] = omega_ref[l] - omega_meas[l];
            }
            // The motor torque K_t·i, limited in torque units (K_t·i_max) so that the current
            // itself is off the critical path.
            match c.controller {
                VelocityController::DisturbanceObserver => {
                    for l in 0..L {
                        let t_hat = y[l] - c.g_jn * omega_meas[l];
                        motor_torque[l] = (jn_kv * err[l] + t_hat).clamp(-torque_max, torque_max);
                    }
                }
                VelocityController::Pi => {
                    for l in 0..L {
                        let unsat = c.jn * (c.kv * err[l] + c.ki * integral[l]);
                        let sat = unsat.clamp(-torque_max, torque_max);
                        // Anti-windup: integrate only while the current is not limited.
                        if sat == unsat {
                            integral[l] += err[l] * c.dt;
                        }
                        motor_torque[l] = sat;
                    }
                }
            }
            for l in 0..L {
                current[l] = motor_torque[l] * c.inv_kt;
                // Disturbance observer state (also the reaction-torque observer): the low-pass
                // of K_t·i + g·J_n·ω, from which T̂ = y − g·J_n·ω.
                y[l] += c.dob_alpha * (motor_torque[l] + c.g_jn * omega_meas[l] - y[l]);
                inv_w[l] = 1.0 / omega[l].max(OMEGA_FLOOR_RAD_S);
            }

            // Feed.
            match c.feed_mode {
                FeedMode::FeedRate => {
                    for l in 0..L {
                        v[l] = feed[l]
                            .max(0.0)
                            .min(stall_per_omega[l] * omega[l].max(OMEGA_FLOOR_RAD_S));
                    }
                }
                FeedMode::Thrust => {
                    for l in 0..L {
                        // m·v̇ = F_h − C·v⁺ − b·v with C = 2π·Cs/ω ≈ 1e5 N·s/m in cortex: time
                        // constant m/C ≈ 10 µs < dt, so backward Euler. The update is linear in
                        // v on each side of 0, so the implicit step is exact algebra.
                        let num = mass[l] * v[l] + c.dt * feed[l];
                        let v_cut =
                            num / (mass[l] + c.dt * (damping[l] + two_pi_thrust[l] * inv_w[l]));
                        v[l] = if v_cut >= 0.0 {
                            v_cut
                        } else {
                            num / (mass[l] + c.dt * damping[l])
                        };
                    }
                }
            }

            // Cutting, and the slave motor with Coulomb + viscous friction and stiction. The
            // cutting torque and the extra load resist rotation like friction: they never drive
            // the shaft backwards. Friction may stop the shaft but never reverse it within a step.
            for l in 0..L {
                let v_pos = v[l].max(0.0);
                let ft = two_pi_thrust[l] * v_pos * inv_w[l];
                let p = power_coeff[l] * v_pos;
                // eq. 6: p = F_t·v + M_r·ω.
                let mr = (p - ft * v_pos).max(0.0) * inv_w[l];
                let drive = motor_torque[l] - c.b * omega[l];
                let resist = coulomb_and_load[l] + mr;
                let w = omega[l];
                omega[l] = if w > 0.0 {
                    (w + dt_inv_j * (drive - resist)).max(0.0)
                } else if w < 0.0 {
                    (w + dt_inv_j * (drive + resist)).min(0.0)
                } else if drive.abs() > static_and_load[l] + mr {
                    dt_inv_j * (drive - drive.signum() * resist)
                } else {
                    w
                };
                x[l] += v[l] * c.dt;
                heat_j[l] += (mr * omega[l].max(0.0) + ft * v_pos) * c.dt;
            }
        }
        for l in 0..L {
            let (rig, bone, input, rng) = &mut lanes[l];
            (
                rig.omega,
                rig.v,
                rig.x,
                rig.dob_y,
                rig.pi_integral,
                rig.master,
            ) = (omega[l], v[l], x[l], y[l], integral[l], master[l]);
            let end = CycleEnd {
                load_nm: input.load_torque_nm,
                two_pi_thrust: two_pi_thrust[l],
                power_coeff: power_coeff[l],
                heat_j: heat_j[l],
                current_a: current[l],
                omega_ref_rad_s: omega_ref[l],
            };
            rig.finish_cycle(bone, &end, &mut **rng);
        }
    }

    /// The end of a cycle, once per cycle: temperature, sensors, haptic torque, the sample.
    fn finish_cycle<R: Rng + ?Sized>(&mut self, bone: &Bone, end: &CycleEnd, rng: &mut R) {
        let CycleEnd {
            load_nm: load,
            two_pi_thrust,
            power_coeff,
            heat_j,
            current_a: current,
            omega_ref_rad_s: omega_ref,
        } = *end;
        let c = &self.c;
        self.t_s += c.period;

        // Bone temperature over the cycle, exact for constant mean power P̄:
        // Θ ← Θ0 + (Θ − Θ0)·e^{−GT/C} + η·P̄/G·(1 − e^{−GT/C}).
        let heat_w = c.eta * heat_j / c.period;
        self.temp_c = if c.inv_g > 0.0 {
            c.theta0
                + (self.temp_c - c.theta0) * c.thermal_decay
                + heat_w * c.inv_g * (1.0 - c.thermal_decay)
        } else {
            self.temp_c + heat_w * c.period_over_c
        };
        if self.temp_c >= c.threshold_c {
            self.time_above_s += c.period;
        }
        // CEM43 = Σ Δt·R^(43 − Θ), R = 0.5 above 43 °C and 0.25 below (Sapareto & Dewey 1984).
        // Below 39 °C nothing is accumulated, as is usual for thermal dose (the rate there is
        // under 0.25⁴ ≈ 0.4 % of real time); it also spares an exp2 per cycle at baseline.
        if self.temp_c >= CEM43_FLOOR_C {
            let exponent = if self.temp_c >= 43.0 {
                self.temp_c - 43.0
            } else {
                2.0 * (self.temp_c - 43.0)
            };
            self.cem43_min += c.period / 60.0 * exponent.exp2();
        }

        // Sensors: one draw per channel per cycle, in a fixed order.
        let mut noise = [0.0f64; 5];
        for n in noise.iter_mut() {
            *n = rng.sample::<f64, _>(StandardNormal);
        }
        let read = |ch: usize, truth: f64| {
            let s = &c.sensors[ch];
            (truth + s.noise_std * c.noise_scale * noise[ch]).clamp(s.min, s.max)
        };
        // Cutting at the end of the cycle, from the final speed and feed, so that the sample
        // satisfies eq. 6 (p = F_t·v + M_r·ω) with its own ω.
        let w = self.omega.max(OMEGA_FLOOR_RAD_S);
        let v_pos = self.v.max(0.0);
        let ft = two_pi_thrust * v_pos / w;
        let p = power_coeff * v_pos;
        let mr = (p - ft * v_pos).max(0.0) / w;
        let torque_true = mr + load;
        self.speed_noise = c.sensors[SPEED].noise_std * c.noise_scale * noise[SPEED];
        let omega_meas =
            (self.omega + self.speed_noise).clamp(c.sensors[SPEED].min, c.sensors[SPEED].max);
        let torque_meas = read(TORQUE, torque_true);
        let t_ext = match c.sensing {
            TorqueSensing::Sensor => torque_meas,
            // Reaction-torque observer: the disturbance estimate minus the identified friction.
            TorqueSensing::Observer => {
                let t_hat = self.dob_y - c.g_jn * omega_meas;
                t_hat - c.obs_coulomb * sign0(omega_meas) - c.obs_viscous * omega_meas
            }
        };
        // Haptic law (paper eq. 2), applied to the trigger during the next cycle.
        self.t_m = c.k_torque * t_ext + c.k_velocity * omega_meas;

        let engaged_r = (self.x.max(0.0) * c.tan_kappa).min(c.radius);
        self.last = CycleSample {
            t_s: self.t_s,
            theta_m_rad: self.master.x,
            omega_ref_rad_s: omega_ref,
            omega_s_rad_s: self.omega,
            omega_meas_rad_s: omega_meas,
            current_a: current,
            t_ext_nm: t_ext,
            t_m_nm: self.t_m,
            thrust_n: ft,
            torque_nm: torque_true,
            cutting_force_n: mr / c.radius,
            power_w: p,
            mrr_m3_s: self.v.max(0.0) * PI * engaged_r * engaged_r,
            feed_rate_m_s: self.v,
            depth_m: self.x,
            temperature_c: self.temp_c,
            time_above_threshold_s: self.time_above_s,
            cem43_min: self.cem43_min,
            layer: bone.layer_at(self.x) as u8,
            thrust_meas_n: read(THRUST, ft),
            torque_meas_nm: torque_meas,
            current_meas_a: read(CURRENT, current),
            position_meas_m: read(POSITION, self.x),
        };
    }
}

/// Sign with sign0(0) = 0 (f64::signum gives ±1 at ±0).
#[inline]
fn sign0(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}
