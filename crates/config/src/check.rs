//! Typed reads of untyped TOML values, each naming its dotted key and what it expected.

use std::path::Path;

use toml::Value;

use crate::ConfigError;

/// What a number must satisfy.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Rule {
    /// Any finite number.
    Finite,
    /// > 0.
    Positive,
    /// ≥ 0.
    NonNegative,
    /// In [lo, hi].
    Range(f64, f64),
    /// A gate's probability: the filter's own [`heli_ekf::filter::GATE_PROBABILITY`], from 0.5 (a
    /// gate rejecting half of good data is no gate) to 1 − 10⁻⁹ (beyond it the χ² quantile
    /// accepts anything).
    Probability,
    /// Either sign, its magnitude in [lo, hi] (a gain whose sign is the airframe's convention and
    /// whose zero would leave a channel dead).
    Magnitude(f64, f64),
}

/// A number's rule and unit (in words, as it reads after "a positive number of": "kilograms",
/// "rad/s"; empty for a pure number).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Num {
    pub rule: Rule,
    pub unit: &'static str,
}

impl Num {
    pub const fn new(rule: Rule, unit: &'static str) -> Self {
        Self { rule, unit }
    }

    /// How the expectation reads in an error message.
    pub fn expected(&self) -> String {
        let of = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" of {}", self.unit)
        };
        match self.rule {
            Rule::Finite => format!("a finite number{of}"),
            Rule::Positive => format!("a positive number{of}"),
            Rule::NonNegative => format!("a non-negative number{of}"),
            Rule::Range(lo, hi) => format!("a number{of} from {} to {}", short(lo), short(hi)),
            Rule::Probability => {
                let r = heli_ekf::filter::GATE_PROBABILITY;
                format!("a probability from {} to {}", r.start(), r.end())
            }
            Rule::Magnitude(lo, hi) => {
                format!(
                    "a number{of} of either sign, its magnitude from {} to {}",
                    short(lo),
                    short(hi)
                )
            }
        }
    }

    fn accepts(&self, v: f64) -> bool {
        v.is_finite()
            && match self.rule {
                Rule::Finite => true,
                Rule::Positive => v > 0.0,
                Rule::NonNegative => v >= 0.0,
                Rule::Range(lo, hi) => (lo..=hi).contains(&v),
                Rule::Probability => heli_ekf::filter::GATE_PROBABILITY.contains(&v),
                Rule::Magnitude(lo, hi) => (lo..=hi).contains(&v.abs()),
            }
    }
}

/// A bound as it reads best: 1e-8 rather than 0.00000001, 1e6 rather than 1000000.
fn short(x: f64) -> String {
    if x != 0.0 && (x.abs() < 1e-3 || x.abs() >= 1e6) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

/// The file being checked, for the errors.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ctx<'a> {
    pub path: &'a Path,
}

/// How a value is shown in an error: as TOML.
pub(crate) fn show(v: &Value) -> String {
    match v {
        Value::Table(_) => "a table".to_owned(),
        other => other.to_string(),
    }
}

impl Ctx<'_> {
    pub fn invalid(
        &self,
        key: &str,
        expected: impl Into<String>,
        found: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            path: self.path.to_owned(),
            key: key.to_owned(),
            expected: expected.into(),
            found: found.into(),
        }
    }

    pub fn missing(&self, key: &str, expected: impl Into<String>) -> ConfigError {
        ConfigError::Missing {
            path: self.path.to_owned(),
            key: key.to_owned(),
            expected: expected.into(),
        }
    }

    /// A number (TOML integer or float) satisfying `num`.
    pub fn number(&self, key: &str, v: &Value, num: Num) -> Result<f64, ConfigError> {
        let x = match v {
            Value::Float(f) => *f,
            // Integers beyond 2^53 lose precision; no key of the schema comes near.
            Value::Integer(i) => *i as f64,
            other => return Err(self.invalid(key, num.expected(), show(other))),
        };
        if num.accepts(x) {
            Ok(x)
        } else {
            Err(self.invalid(key, num.expected(), show(v)))
        }
    }

    /// A required number.
    pub fn req_number(&self, key: &str, v: &Option<Value>, num: Num) -> Result<f64, ConfigError> {
        match v {
            Some(v) => self.number(key, v, num),
            None => Err(self.missing(key, num.expected())),
        }
    }

    /// An optional number, `default` when absent.
    pub fn opt_number(
        &self,
        key: &str,
        v: &Option<Value>,
        default: f64,
        num: Num,
    ) -> Result<f64, ConfigError> {
        v.as_ref().map_or(Ok(default), |v| self.number(key, v, num))
    }

    /// An integer in `[lo, hi]`; `unit` in words ("microseconds"; empty for none).
    pub fn integer(
        &self,
        key: &str,
        v: &Value,
        lo: i64,
        hi: i64,
        unit: &str,
    ) -> Result<i64, ConfigError> {
        let of = if unit.is_empty() {
            String::new()
        } else {
            format!(" of {unit}")
        };
        let expected = format!("an integer number{of} from {lo} to {hi}");
        match v {
            Value::Integer(i) if (lo..=hi).contains(i) => Ok(*i),
            other => Err(self.invalid(key, expected, show(other))),
        }
    }

    /// An array of exactly `N` elements, each read by `item` under `key[i]`.
    pub fn array<T: Copy + Default, const N: usize>(
        &self,
        key: &str,
        v: &Value,
        what: &str,
        mut item: impl FnMut(&str, &Value) -> Result<T, ConfigError>,
    ) -> Result<[T; N], ConfigError> {
        let expected = format!("an array of {N} {what}");
        let Value::Array(items) = v else {
            return Err(self.invalid(key, expected, show(v)));
        };
        if items.len() != N {
            return Err(self.invalid(
                key,
                expected,
                format!("{} (an array of {})", show(v), items.len()),
            ));
        }
        let mut out = [T::default(); N];
        for (i, (slot, value)) in out.iter_mut().zip(items).enumerate() {
            *slot = item(&format!("{key}[{i}]"), value)?;
        }
        Ok(out)
    }

    /// A string.
    pub fn string<'v>(
        &self,
        key: &str,
        v: &'v Value,
        expected: &str,
    ) -> Result<&'v str, ConfigError> {
        match v {
            Value::String(s) => Ok(s),
            other => Err(self.invalid(key, expected, show(other))),
        }
    }
}
