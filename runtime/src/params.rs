//! Node parameters: typed values, run-time metadata (name, type, default, range/choices, unit, doc) and the
//! [`params!`](crate::params) macro that declares a params struct together with its metadata.

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

/// Why a param value was refused: by its spec ([`ParamSpec::check`]), as a command-line string
/// ([`ParamSpec::parse_cli`]), or by a params struct's field ([`Params::from_map`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("{value:?} is not one of {choices:?}")]
    NotAChoice {
        value: String,
        choices: &'static [&'static str],
    },
    #[error("expected {expected}, got {got}")]
    WrongKind {
        expected: ParamKind,
        got: ParamValue,
    },
    #[error("NaN is not allowed")]
    NaN,
    #[error("{0} is not a finite number (a literal beyond ±1.8e308 reads as infinite)")]
    Infinite(f64),
    #[error("{value} is below the minimum {min}")]
    BelowMin { value: f64, min: f64 },
    #[error("{value} is above the maximum {max}")]
    AboveMax { value: f64, max: f64 },
    #[error("expected true or false, got {0:?}")]
    NotABool(String),
    #[error("expected an integer, got {0:?}")]
    NotAnInteger(String),
    #[error("expected a number, got {0:?}")]
    NotANumber(String),
    /// A value of the param's kind that its field's type cannot hold (a negative count).
    #[error("param `{param}`: cannot use {value} here")]
    Unusable {
        param: &'static str,
        value: ParamValue,
    },
}

/// The type of a parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ParamKind {
    Bool,
    Int,
    Float,
    Str,
    /// A choice among fixed strings (see [`ParamSpec::choices`]).
    Choice,
    /// A file or folder that the node reads; its content is part of the cache key.
    InputPath,
    /// A file that the node writes.
    OutputPath,
}

impl fmt::Display for ParamKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ParamKind::Bool => "bool",
            ParamKind::Int => "int",
            ParamKind::Float => "float",
            ParamKind::Str => "string",
            ParamKind::Choice => "choice",
            ParamKind::InputPath => "input path",
            ParamKind::OutputPath => "output path",
        })
    }
}

/// A parameter value.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ParamValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Int(i) => write!(f, "{i}"),
            ParamValue::Float(x) => write!(f, "{x}"),
            ParamValue::Str(s) => write!(f, "{s:?}"),
        }
    }
}

impl ParamValue {
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            ParamValue::Int(i) => Some(*i as f64),
            ParamValue::Float(x) => Some(*x),
            _ => None,
        }
    }
    pub fn as_str(&self) -> Option<&str> {
        match self {
            ParamValue::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// Metadata of one parameter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ParamSpec {
    pub name: &'static str,
    pub kind: ParamKind,
    pub default: ParamValue,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub choices: &'static [&'static str],
    pub unit: &'static str,
    pub doc: &'static str,
}

impl ParamSpec {
    pub fn new(
        name: &'static str,
        kind: ParamKind,
        default: ParamValue,
        doc: &'static str,
    ) -> Self {
        ParamSpec {
            name,
            kind,
            default,
            min: None,
            max: None,
            choices: &[],
            unit: "",
            doc,
        }
    }
    /// Inclusive numeric range.
    pub fn range(mut self, min: f64, max: f64) -> Self {
        self.min = Some(min);
        self.max = Some(max);
        self
    }
    pub fn min(mut self, min: f64) -> Self {
        self.min = Some(min);
        self
    }
    pub fn unit(mut self, unit: &'static str) -> Self {
        self.unit = unit;
        self
    }
    /// Restrict a string parameter to fixed choices.
    pub fn choices(mut self, choices: &'static [&'static str]) -> Self {
        self.kind = ParamKind::Choice;
        self.choices = choices;
        self
    }
    /// Mark a path parameter as a file the node reads (content-hashed into the cache key, watched).
    pub fn input_file(mut self) -> Self {
        self.kind = ParamKind::InputPath;
        self
    }
    /// Mark a path parameter as a file the node writes.
    pub fn output_file(mut self) -> Self {
        self.kind = ParamKind::OutputPath;
        self
    }

    /// Check a value against this spec, converting ints to floats where a float is expected.
    pub fn check(&self, v: ParamValue) -> Result<ParamValue, ParamError> {
        let v = match (self.kind, v) {
            (ParamKind::Bool, v @ ParamValue::Bool(_)) => v,
            (ParamKind::Int, v @ ParamValue::Int(_)) => v,
            (ParamKind::Float, ParamValue::Int(i)) => ParamValue::Float(i as f64),
            (ParamKind::Float, v @ ParamValue::Float(_)) => v,
            (
                ParamKind::Str | ParamKind::InputPath | ParamKind::OutputPath,
                v @ ParamValue::Str(_),
            ) => v,
            (ParamKind::Choice, ParamValue::Str(s)) => {
                if self.choices.contains(&s.as_str()) {
                    ParamValue::Str(s)
                } else {
                    return Err(ParamError::NotAChoice {
                        value: s,
                        choices: self.choices,
                    });
                }
            }
            (expected, got) => return Err(ParamError::WrongKind { expected, got }),
        };
        if let Some(x) = v.as_f64() {
            if x.is_nan() {
                return Err(ParamError::NaN);
            }
            if x.is_infinite() {
                return Err(ParamError::Infinite(x));
            }
            if let Some(min) = self.min {
                if x < min {
                    return Err(ParamError::BelowMin { value: x, min });
                }
            }
            if let Some(max) = self.max {
                if x > max {
                    return Err(ParamError::AboveMax { value: x, max });
                }
            }
        }
        Ok(v)
    }

    /// Parse a command-line string (`--set id.param=VALUE`) by this parameter's type. Strings need no quotes.
    pub fn parse_cli(&self, s: &str) -> Result<ParamValue, ParamError> {
        let v = match self.kind {
            ParamKind::Bool => match s {
                "true" | "1" | "yes" | "on" => ParamValue::Bool(true),
                "false" | "0" | "no" | "off" => ParamValue::Bool(false),
                _ => return Err(ParamError::NotABool(s.to_string())),
            },
            ParamKind::Int => ParamValue::Int(
                s.trim()
                    .parse()
                    .map_err(|_| ParamError::NotAnInteger(s.to_string()))?,
            ),
            ParamKind::Float => ParamValue::Float(
                s.trim()
                    .parse()
                    .map_err(|_| ParamError::NotANumber(s.to_string()))?,
            ),
            _ => {
                let t = s.trim();
                let unquoted = t
                    .strip_prefix('"')
                    .and_then(|t| t.strip_suffix('"'))
                    .unwrap_or(t);
                ParamValue::Str(unquoted.to_string())
            }
        };
        self.check(v)
    }
}

/// Resolved parameter values of one node instance (every declared param present).
pub type ParamMap = BTreeMap<String, ParamValue>;

/// A Rust type usable as a parameter field.
pub trait ParamType: Sized {
    const KIND: ParamKind;
    fn to_param(&self) -> ParamValue;
    fn from_param(v: &ParamValue) -> Option<Self>;
}

impl ParamType for bool {
    const KIND: ParamKind = ParamKind::Bool;
    fn to_param(&self) -> ParamValue {
        ParamValue::Bool(*self)
    }
    fn from_param(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Bool(b) => Some(*b),
            _ => None,
        }
    }
}

macro_rules! int_param {
    ($($t:ty),*) => {$(
        impl ParamType for $t {
            const KIND: ParamKind = ParamKind::Int;
            fn to_param(&self) -> ParamValue {
                ParamValue::Int(*self as i64)
            }
            fn from_param(v: &ParamValue) -> Option<Self> {
                match v {
                    ParamValue::Int(i) => <$t>::try_from(*i).ok(),
                    _ => None,
                }
            }
        }
    )*};
}
int_param!(i32, i64, u32, u64, usize);

macro_rules! float_param {
    ($($t:ty),*) => {$(
        impl ParamType for $t {
            const KIND: ParamKind = ParamKind::Float;
            fn to_param(&self) -> ParamValue {
                ParamValue::Float(*self as f64)
            }
            fn from_param(v: &ParamValue) -> Option<Self> {
                v.as_f64().map(|x| x as $t)
            }
        }
    )*};
}
float_param!(f32, f64);

impl ParamType for String {
    const KIND: ParamKind = ParamKind::Str;
    fn to_param(&self) -> ParamValue {
        ParamValue::Str(self.clone())
    }
    fn from_param(v: &ParamValue) -> Option<Self> {
        v.as_str().map(str::to_string)
    }
}

impl ParamType for PathBuf {
    const KIND: ParamKind = ParamKind::Str;
    fn to_param(&self) -> ParamValue {
        ParamValue::Str(self.to_string_lossy().into_owned())
    }
    fn from_param(v: &ParamValue) -> Option<Self> {
        v.as_str().map(PathBuf::from)
    }
}

/// A params struct: defaults, metadata, and conversion from a resolved [`ParamMap`].
pub trait Params: Default + Sized {
    fn specs() -> Vec<ParamSpec>;
    fn from_map(map: &ParamMap) -> Result<Self, ParamError>;
    /// Every param's value by name (the inverse of [`Params::from_map`]; hash it to key on all params).
    fn to_map(&self) -> ParamMap;
}

/// Parameters of a node with none.
#[derive(Default, Clone, Debug)]
pub struct NoParams;

impl Params for NoParams {
    fn specs() -> Vec<ParamSpec> {
        Vec::new()
    }
    fn from_map(_: &ParamMap) -> Result<Self, ParamError> {
        Ok(NoParams)
    }
    fn to_map(&self) -> ParamMap {
        ParamMap::new()
    }
}

/// Declare a params struct with defaults and run-time metadata.
///
/// ```
/// t4d_runtime::params! {
///     /// Parameters of an example node.
///     pub struct ExampleParams {
///         /// Iterations per frame.
///         iterations: u32 = 10, "Gauss-Newton iterations per frame", range(1.0, 100.0);
///         sigma: f64 = 0.05, "node coverage", range(0.001, 10.0), unit("m");
///         mode: String = "fast".to_string(), "solver", choices(&["fast", "exact"]);
///         path: std::path::PathBuf = "in.glb".into(), "file to read", input_file();
///     }
/// }
/// use t4d_runtime::Params;
/// assert_eq!(ExampleParams::default().iterations, 10);
/// assert_eq!(ExampleParams::specs().len(), 4);
/// ```
#[macro_export]
macro_rules! params {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[$fmeta:meta])*
                $field:ident : $ty:ty = $default:expr, $doc:literal $(, $key:ident ( $($arg:expr),* ))* ;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq)]
        $vis struct $name {
            $( $(#[$fmeta])* #[doc = $doc] pub $field: $ty, )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $crate::params::Params for $name {
            fn specs() -> Vec<$crate::params::ParamSpec> {
                let d = Self::default();
                vec![$(
                    $crate::params::ParamSpec::new(
                        stringify!($field),
                        <$ty as $crate::params::ParamType>::KIND,
                        $crate::params::ParamType::to_param(&d.$field),
                        $doc,
                    ) $( .$key($($arg),*) )*
                ),*]
            }
            fn from_map(
                map: &$crate::params::ParamMap,
            ) -> Result<Self, $crate::params::ParamError> {
                #[allow(unused_mut)]
                let mut p = Self::default();
                $(
                    if let Some(v) = map.get(stringify!($field)) {
                        p.$field = <$ty as $crate::params::ParamType>::from_param(v)
                            .ok_or_else(|| $crate::params::ParamError::Unusable {
                                param: stringify!($field),
                                value: v.clone(),
                            })?;
                    }
                )*
                Ok(p)
            }
            fn to_map(&self) -> $crate::params::ParamMap {
                #[allow(unused_mut)]
                let mut m = $crate::params::ParamMap::new();
                $(
                    m.insert(
                        stringify!($field).to_string(),
                        $crate::params::ParamType::to_param(&self.$field),
                    );
                )*
                m
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::params! {
        struct P {
            n: u32 = 3, "count", range(1.0, 10.0);
            x: f64 = 0.5, "ratio", range(0.0, 1.0), unit("m");
            mode: String = "a".into(), "mode", choices(&["a", "b"]);
        }
    }

    #[test]
    fn specs_and_checks() {
        let s = P::specs();
        assert_eq!(s[0].default, ParamValue::Int(3));
        assert_eq!(s[1].unit, "m");
        assert_eq!(s[2].kind, ParamKind::Choice);
        assert!(s[0].check(ParamValue::Int(11)).is_err());
        assert_eq!(s[1].check(ParamValue::Int(1)), Ok(ParamValue::Float(1.0)));
        assert!(s[2].check(ParamValue::Str("c".into())).is_err());
        assert!(s[0].check(ParamValue::Float(1.0)).is_err());
        assert_eq!(s[2].parse_cli("b"), Ok(ParamValue::Str("b".into())));
        let mut m = ParamMap::new();
        m.insert("n".into(), ParamValue::Int(7));
        let p = P::from_map(&m).unwrap();
        assert_eq!(p.n, 7);
        assert_eq!(P::from_map(&p.to_map()).unwrap(), p);
        assert_eq!(p.to_map().len(), 3);
    }
}
