//! Checks of a restored env's state (below everything but [`crate::error`]): what
//! [`crate::engine::Batch::restore`] and the envs' `adopt` use to refuse a state no real
//! episode could have reached, naming the field.
//!
//! A snapshot's state is sealed by a key, and whoever holds the key can seal any bytes: a
//! state is therefore checked as strictly as a configuration. Three kinds of check, each
//! answering `Err("field.path: reason")`:
//!
//! - [`same`]: a value the session's configuration or the episode's draws fix (the timing,
//!   the bone's profile, the hand) must be the one they give; the env then uses the
//!   recomputed value, never the stored one.
//! - [`within`] and friends: a value of the dynamic state must lie where the physics can take
//!   it (a depth between the start and the critical structure, a cursor inside the bone, a
//!   counter under the time limit).
//! - [`all_finite`]: every float of the state is finite and of a magnitude no simulated
//!   quantity reaches ([`MAX_MAGNITUDE`]), but for the few fields that hold ∞ or NaN as
//!   "not yet" ([`Sentinel`]).
//!
//! The walk over a state's fields is a serde [`Serializer`] that hands each leaf to a
//! visitor with its dotted path (`core.rig.x`, `obs[3]`), so that nothing a state holds is
//! left out of [`all_finite`] when a field is added.

use serde::ser::{self, Serialize, Serializer};
use std::fmt;

/// The result of a check: `Err("field.path: reason")`.
pub type Checked = Result<(), String>;

/// Largest magnitude a float of a restored state may have. Nothing simulated comes near
/// (the largest, a Kalman covariance, starts at 1e6; a depth is under a metre), and a step's
/// arithmetic on values under it stays finite.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// A number as a message shows it: plainly, or in exponent form when plainly it would be
/// long (`1e30`, `1e-9`).
pub fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-5..1e16).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// `path` prefixed to the path of an error from a field inside it.
pub fn within_field(path: &str, checked: Checked) -> Checked {
    checked.map_err(|e| format!("{path}.{e}"))
}

/// `value` in `[lo, hi]` (NaN is not).
pub fn within(path: &str, value: f64, lo: f64, hi: f64) -> Checked {
    if value >= lo && value <= hi {
        Ok(())
    } else {
        Err(format!(
            "{path} = {} is outside [{}, {}]",
            num(value),
            num(lo),
            num(hi)
        ))
    }
}

/// `value` in `[lo, hi]` or +∞ (a time that has not come yet).
pub fn within_or_never(path: &str, value: f64, lo: f64, hi: f64) -> Checked {
    if value == f64::INFINITY {
        Ok(())
    } else {
        within(path, value, lo, hi).map_err(|e| format!("{e} (nor +inf, never)"))
    }
}

/// A count `value` of at most `max`.
pub fn count_at_most(path: &str, value: u64, max: u64, what: &str) -> Checked {
    if value <= max {
        Ok(())
    } else {
        Err(format!("{path} = {value} is more than {max} ({what})"))
    }
}

/// One value of a state's fields, as the walk hands it over.
#[derive(Debug, Clone, PartialEq)]
pub enum Leaf {
    Float(f64),
    Int(i128),
    UInt(u128),
    Bool(bool),
    Text(String),
    /// `None`, `()`, or a unit struct.
    Unit,
}

impl Leaf {
    /// Equal, floats by value (NaN equal to nothing, so a NaN is always named).
    fn same_as(&self, other: &Leaf) -> bool {
        match (self, other) {
            (Leaf::Float(a), Leaf::Float(b)) => a == b,
            (a, b) => a == b,
        }
    }
}

impl fmt::Display for Leaf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Leaf::Float(v) => f.write_str(&num(*v)),
            Leaf::Int(v) => write!(f, "{v}"),
            Leaf::UInt(v) => write!(f, "{v}"),
            Leaf::Bool(v) => write!(f, "{v}"),
            Leaf::Text(v) => write!(f, "{v}"),
            Leaf::Unit => f.write_str("none"),
        }
    }
}

/// Every leaf of `value` with its dotted path, in serde's order.
pub fn leaves<T: Serialize + ?Sized>(value: &T) -> Vec<(String, Leaf)> {
    let mut out = Vec::new();
    let _ = walk(value, &mut |path, leaf| {
        out.push((path.to_string(), leaf));
        Ok(())
    });
    out
}

/// Where a leaf is: the fields and indices from the top, shown dotted (`core.rig.x`,
/// `obs[3]`). Made into a string only for a message.
#[derive(Debug, Clone, Copy)]
pub struct Path<'a>(&'a [Segment]);

/// One step of a [`Path`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segment {
    /// A struct's field, or an enum's variant.
    Field(&'static str),
    /// A sequence's or tuple's element.
    Index(usize),
}

impl Path<'_> {
    /// The name of the field the leaf is (its last segment), if it is a field.
    pub fn field(&self) -> Option<&'static str> {
        match self.0.last() {
            Some(Segment::Field(name)) => Some(name),
            _ => None,
        }
    }
}

impl fmt::Display for Path<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Segment::Field(name) if i == 0 => f.write_str(name)?,
                Segment::Field(name) => write!(f, ".{name}")?,
                Segment::Index(k) => write!(f, "[{k}]")?,
            }
        }
        Ok(())
    }
}

/// `got` (what the state holds at `path`) must equal `want` (what the session's configuration
/// and the env's seed and episode give): otherwise the first leaf that differs is named.
/// Compared leaf by leaf, floats by value (a NaN is never the same, so it is always named).
pub fn same<T: Serialize + ?Sized>(path: &str, got: &T, want: &T) -> Checked {
    // Equal bytes are equal leaves (the common case, without a walk).
    let bytes = |v: &T| postcard::to_extend(v, Vec::with_capacity(2048));
    if let (Ok(a), Ok(b)) = (bytes(got), bytes(want)) {
        if a == b {
            return Ok(());
        }
    }
    let (g, w) = (leaves(got), leaves(want));
    if g.len() == w.len()
        && g.iter()
            .zip(&w)
            .all(|((p, a), (q, b))| p == q && a.same_as(b))
    {
        return Ok(());
    }
    let join = |p: &str| {
        if p.is_empty() {
            path.to_string()
        } else if path.is_empty() {
            p.to_string()
        } else if p.starts_with('[') {
            format!("{path}{p}")
        } else {
            format!("{path}.{p}")
        }
    };
    for ((p, a), (q, b)) in g.iter().zip(&w) {
        if p != q || !a.same_as(b) {
            return Err(format!(
                "{} = {a} where this session's configuration and the env's seed and episode give {b}",
                join(p)
            ));
        }
    }
    Err(format!(
        "{path}: not what this session's configuration and the env's seed and episode give"
    ))
}

/// What a field may hold besides a finite value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sentinel {
    /// +∞: a time that has not come (onset, alarm, release).
    Never,
    /// NaN: a filter's "no reading yet".
    Unset,
}

/// Every float of `value` finite and at most [`MAX_MAGNITUDE`] in size, but for the fields
/// whose last path segment is named in `sentinels` (which may also hold their sentinel), and
/// for the subtrees in `skip` (dotted paths: the configuration's tables, validated when the
/// session was made, which the state holds as the session's own).
pub fn all_finite<T: Serialize + ?Sized>(
    value: &T,
    sentinels: &[(&str, Sentinel)],
    skip: &[&str],
) -> Checked {
    walk(value, &mut |at, leaf| {
        let Leaf::Float(v) = leaf else { return Ok(()) };
        if v.is_finite() && v.abs() <= MAX_MAGNITUDE {
            return Ok(());
        }
        let name = at.field().unwrap_or("");
        let path = &at.to_string();
        let under = |s: &str| {
            path == s
                || path
                    .strip_prefix(s)
                    .is_some_and(|rest| rest.starts_with('.') || rest.starts_with('['))
        };
        if skip.iter().any(|s| under(s)) {
            return Ok(());
        }
        let allowed = sentinels.iter().any(|&(n, s)| {
            n == name
                && match s {
                    Sentinel::Never => v == f64::INFINITY,
                    Sentinel::Unset => v.is_nan(),
                }
        });
        if allowed {
            Ok(())
        } else if v.is_finite() {
            Err(format!(
                "{path} = {} is larger than any simulated quantity (|x| ≤ {MAX_MAGNITUDE:e})",
                num(v)
            ))
        } else {
            Err(format!("{path} = {v} is not finite"))
        }
    })
}

/// Hands every leaf of `value` with its path to `visit`; stops at the first error.
pub fn walk<T: Serialize + ?Sized>(
    value: &T,
    visit: &mut dyn FnMut(&Path<'_>, Leaf) -> Checked,
) -> Checked {
    let mut w = Walker {
        path: Vec::new(),
        visit,
    };
    value.serialize(&mut w).map_err(|e| e.0)
}

/// The walk's error: a check's message (or serde's, which a state's types never raise).
#[derive(Debug)]
pub struct WalkError(String);

impl fmt::Display for WalkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for WalkError {}

impl ser::Error for WalkError {
    fn custom<M: fmt::Display>(msg: M) -> Self {
        WalkError(msg.to_string())
    }
}

struct Walker<'a> {
    path: Vec<Segment>,
    visit: &'a mut dyn FnMut(&Path<'_>, Leaf) -> Checked,
}

impl Walker<'_> {
    fn leaf(&mut self, leaf: Leaf) -> Result<(), WalkError> {
        (self.visit)(&Path(&self.path), leaf).map_err(WalkError)
    }

    /// Serialises `value` under `segment`.
    fn under<T: Serialize + ?Sized>(
        &mut self,
        segment: Segment,
        value: &T,
    ) -> Result<(), WalkError> {
        self.path.push(segment);
        let r = value.serialize(&mut *self);
        self.path.pop();
        r
    }
}

/// A compound (struct, sequence, tuple, map) being walked: its walker and the next index.
struct Compound<'w, 'a> {
    w: &'w mut Walker<'a>,
    index: usize,
}

impl Compound<'_, '_> {
    fn element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        let i = self.index;
        self.index += 1;
        self.w.under(Segment::Index(i), value)
    }
}

macro_rules! leaf_methods {
    ($($name:ident($t:ty) => $leaf:expr;)*) => {
        $(fn $name(self, v: $t) -> Result<(), WalkError> {
            #[allow(clippy::redundant_closure_call)]
            self.leaf(($leaf)(v))
        })*
    };
}

impl<'w, 'a> Serializer for &'w mut Walker<'a> {
    type Ok = ();
    type Error = WalkError;
    type SerializeSeq = Compound<'w, 'a>;
    type SerializeTuple = Compound<'w, 'a>;
    type SerializeTupleStruct = Compound<'w, 'a>;
    type SerializeTupleVariant = Compound<'w, 'a>;
    type SerializeMap = Compound<'w, 'a>;
    type SerializeStruct = Compound<'w, 'a>;
    type SerializeStructVariant = Compound<'w, 'a>;

    leaf_methods! {
        serialize_bool(bool) => Leaf::Bool;
        serialize_i8(i8) => |v| Leaf::Int(i128::from(v));
        serialize_i16(i16) => |v| Leaf::Int(i128::from(v));
        serialize_i32(i32) => |v| Leaf::Int(i128::from(v));
        serialize_i64(i64) => |v| Leaf::Int(i128::from(v));
        serialize_i128(i128) => Leaf::Int;
        serialize_u8(u8) => |v| Leaf::UInt(u128::from(v));
        serialize_u16(u16) => |v| Leaf::UInt(u128::from(v));
        serialize_u32(u32) => |v| Leaf::UInt(u128::from(v));
        serialize_u64(u64) => |v| Leaf::UInt(u128::from(v));
        serialize_u128(u128) => Leaf::UInt;
        serialize_f32(f32) => |v| Leaf::Float(f64::from(v));
        serialize_f64(f64) => Leaf::Float;
        serialize_char(char) => |v: char| Leaf::Text(v.to_string());
        serialize_str(&str) => |v: &str| Leaf::Text(v.to_string());
        serialize_bytes(&[u8]) => |v: &[u8]| Leaf::Text(format!("{v:?}"));
    }

    fn serialize_none(self) -> Result<(), WalkError> {
        self.leaf(Leaf::Unit)
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), WalkError> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<(), WalkError> {
        self.leaf(Leaf::Unit)
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), WalkError> {
        self.leaf(Leaf::Unit)
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
    ) -> Result<(), WalkError> {
        self.leaf(Leaf::Text(variant.to_string()))
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), WalkError> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        value: &T,
    ) -> Result<(), WalkError> {
        self.under(Segment::Field(variant), value)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Compound<'w, 'a>, WalkError> {
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_tuple(self, _: usize) -> Result<Compound<'w, 'a>, WalkError> {
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_tuple_struct(
        self,
        _: &'static str,
        _: usize,
    ) -> Result<Compound<'w, 'a>, WalkError> {
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'w, 'a>, WalkError> {
        self.path.push(Segment::Field(variant));
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Compound<'w, 'a>, WalkError> {
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Compound<'w, 'a>, WalkError> {
        Ok(Compound { w: self, index: 0 })
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Result<Compound<'w, 'a>, WalkError> {
        self.path.push(Segment::Field(variant));
        Ok(Compound { w: self, index: 0 })
    }
}

impl ser::SerializeSeq for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WalkError> {
        Ok(())
    }
}

impl ser::SerializeTuple for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WalkError> {
        Ok(())
    }
}

impl ser::SerializeTupleStruct for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WalkError> {
        Ok(())
    }
}

/// A variant's segment was pushed when it began: taken off at its end.
fn end_variant(w: &mut Walker<'_>) {
    w.path.pop();
}

impl ser::SerializeTupleVariant for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WalkError> {
        end_variant(self.w);
        Ok(())
    }
}

impl ser::SerializeMap for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, _: &T) -> Result<(), WalkError> {
        Ok(())
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WalkError> {
        self.element(value)
    }
    fn end(self) -> Result<(), WalkError> {
        Ok(())
    }
}

impl ser::SerializeStruct for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), WalkError> {
        self.w.under(Segment::Field(key), value)
    }
    fn end(self) -> Result<(), WalkError> {
        Ok(())
    }
}

impl ser::SerializeStructVariant for Compound<'_, '_> {
    type Ok = ();
    type Error = WalkError;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), WalkError> {
        self.w.under(Segment::Field(key), value)
    }
    fn end(self) -> Result<(), WalkError> {
        end_variant(self.w);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, PartialEq)]
    struct Inner {
        x: f64,
        at: Option<f64>,
        pair: [(f64, f64); 2],
    }

    #[derive(serde::Serialize, PartialEq)]
    struct Outer {
        n: u32,
        inner: Inner,
        values: Vec<f32>,
        onset_time_s: f64,
    }

    fn outer() -> Outer {
        Outer {
            n: 3,
            inner: Inner {
                x: 1.5,
                at: Some(2.0),
                pair: [(1.0, 2.0), (3.0, 4.0)],
            },
            values: vec![0.5, 0.25],
            onset_time_s: f64::INFINITY,
        }
    }

    #[test]
    fn the_walk_names_every_leaf_by_its_path() {
        let paths: Vec<String> = leaves(&outer()).into_iter().map(|(p, _)| p).collect();
        assert_eq!(
            paths,
            [
                "n",
                "inner.x",
                "inner.at",
                "inner.pair[0][0]",
                "inner.pair[0][1]",
                "inner.pair[1][0]",
                "inner.pair[1][1]",
                "values[0]",
                "values[1]",
                "onset_time_s"
            ]
        );
    }

    #[test]
    fn a_non_finite_value_is_named_unless_it_is_a_sentinel() {
        let sentinels = [("onset_time_s", Sentinel::Never)];
        assert_eq!(all_finite(&outer(), &sentinels, &[]), Ok(()));
        let mut o = outer();
        o.inner.pair[1].0 = f64::NAN;
        assert_eq!(
            all_finite(&o, &sentinels, &[]),
            Err("inner.pair[1][0] = NaN is not finite".into())
        );
        assert_eq!(all_finite(&o, &sentinels, &["inner"]), Ok(()));
        let mut o = outer();
        o.onset_time_s = f64::NAN;
        assert!(all_finite(&o, &sentinels, &[]).is_err());
        let mut o = outer();
        o.values[1] = 1e30;
        assert_eq!(all_finite(&o, &sentinels, &[]), Ok(()));
        o.inner.x = -1e300;
        assert!(all_finite(&o, &sentinels, &[])
            .unwrap_err()
            .starts_with("inner.x = -1e300 is larger"));
    }

    #[test]
    fn same_names_the_first_leaf_that_differs() {
        let mut o = outer();
        assert_eq!(same("env", &o, &outer()), Ok(()));
        o.inner.at = None;
        assert_eq!(
            same("env", &o, &outer()),
            Err("env.inner.at = none where this session's configuration and the env's seed and episode give 2".into())
        );
        assert!(same("dt_s", &0.0, &1e-4)
            .unwrap_err()
            .starts_with("dt_s = 0 where"));
    }
}
