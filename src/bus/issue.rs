//! The one config-issue type and the one validation trait every config table implements.

use std::fmt::{self, Display};

/// One rejected config value: the key's dotted path, what it held, what would be accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key} = {value}: {allowed}")]
pub struct ConfigIssue {
    /// Dotted path of the key, relative to the table that was validated (see [`Self::within`]).
    pub key: String,
    /// The offending value as written.
    pub value: String,
    /// What would have been accepted.
    pub allowed: String,
}

impl ConfigIssue {
    pub fn new(key: impl Into<String>, value: impl Display, allowed: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// An issue whose `allowed` reads "expected `what`".
    pub fn expected(key: impl Into<String>, value: impl Display, what: impl Display) -> Self {
        Self::new(key, value, format!("expected {what}"))
    }

    /// Prefixes the key with the path of the enclosing table, e.g. `fx` -> `depth.fx`.
    pub fn within(mut self, parent: &str) -> Self {
        self.key = joined(parent, &self.key);
        self
    }
}

/// `parent.key`, or `key` at the top level.
fn joined(parent: &str, key: &str) -> String {
    match parent.is_empty() {
        true => key.to_string(),
        false => format!("{parent}.{key}"),
    }
}

/// Every issue found, reported together so a user fixes them in one pass.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ConfigIssues(pub Vec<ConfigIssue>);

impl Display for ConfigIssues {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, issue) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{issue}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigIssues {}

impl std::ops::Deref for ConfigIssues {
    type Target = [ConfigIssue];

    fn deref(&self) -> &[ConfigIssue] {
        &self.0
    }
}

impl From<ConfigIssue> for ConfigIssues {
    fn from(issue: ConfigIssue) -> Self {
        Self(vec![issue])
    }
}

impl ConfigIssues {
    /// Prefixes every key with the path of the enclosing table.
    pub fn within(self, parent: &str) -> Self {
        Self(
            self.0
                .into_iter()
                .map(|issue| issue.within(parent))
                .collect(),
        )
    }

    /// The keys of the issues, in the order found.
    pub fn keys(&self) -> Vec<&str> {
        self.0.iter().map(|issue| issue.key.as_str()).collect()
    }
}

/// A config table that checks its own values.
pub trait Validate {
    /// Reports every problem of this table to `check`.
    fn check(&self, check: &mut Checker<'_>);

    /// Every problem, keys relative to this table.
    fn validate(&self) -> Result<(), ConfigIssues> {
        self.validate_at("")
    }

    /// Every problem, keys under `at` (where the table sits in the file).
    fn validate_at(&self, at: &str) -> Result<(), ConfigIssues> {
        collect(at, |check| self.check(check))
    }
}

/// Runs `checks` on a checker for keys under `at`; every issue it reported, or `Ok`.
pub fn collect(at: &str, checks: impl FnOnce(&mut Checker<'_>)) -> Result<(), ConfigIssues> {
    let mut issues = Vec::new();
    checks(&mut Checker::new(at, &mut issues));
    match issues.is_empty() {
        true => Ok(()),
        false => Err(ConfigIssues(issues)),
    }
}

/// A value a range check can bound: floats must also be finite.
pub trait Bounded: Copy + PartialOrd + fmt::Display {
    /// How an allowed range names its values: "a finite number" or "an integer".
    const KIND: &'static str;
    fn is_finite_value(self) -> bool;
}

macro_rules! bounded {
    (float: $($f:ty),*; int: $($i:ty),*) => {
        $(impl Bounded for $f {
            const KIND: &'static str = "a finite number";
            fn is_finite_value(self) -> bool { self.is_finite() }
        })*
        $(impl Bounded for $i {
            const KIND: &'static str = "an integer";
            fn is_finite_value(self) -> bool { true }
        })*
    };
}
bounded!(float: f32, f64; int: u8, u16, u32, u64, usize);

/// Collects the issues of one table, each key under the table's path. The range checks return
/// whether the value passed, for checks that depend on it.
pub struct Checker<'a> {
    at: String,
    issues: &'a mut Vec<ConfigIssue>,
}

impl<'a> Checker<'a> {
    pub fn new(at: &str, issues: &'a mut Vec<ConfigIssue>) -> Self {
        Self {
            at: at.to_string(),
            issues,
        }
    }

    /// Checks a nested table, its keys under `key`.
    pub fn table(&mut self, key: &str, table: &dyn Validate) {
        let at = joined(&self.at, key);
        table.check(&mut Checker::new(&at, self.issues));
    }

    pub fn reject(&mut self, key: &str, value: impl Display, allowed: impl Into<String>) {
        self.issues
            .push(ConfigIssue::new(key, value, allowed).within(&self.at));
    }

    /// Rejects `value` unless `ok`, saying "expected `what`".
    pub fn expect(&mut self, ok: bool, key: &str, value: impl Display, what: impl Display) -> bool {
        if !ok {
            self.reject(key, value, format!("expected {what}"));
        }
        ok
    }

    /// `value` in `[min, max]` (and finite).
    pub fn range<T: Bounded>(&mut self, key: &str, value: T, min: T, max: T) -> bool {
        let ok = value.is_finite_value() && min <= value && value <= max;
        self.expect(ok, key, value, format!("{} in [{min}, {max}]", T::KIND))
    }

    /// `value` in `[min, max]` (and finite), the allowed range written `min..=max` and then
    /// `unit` (a unit, and why the bounds are what they are).
    pub fn range_in<T: Bounded>(
        &mut self,
        key: &str,
        value: T,
        [min, max]: [T; 2],
        unit: impl Display,
    ) -> bool {
        let ok = value.is_finite_value() && min <= value && value <= max;
        self.expect(ok, key, value, format!("{min}..={max} {unit}"))
    }

    /// `value` in `(0, max]` (and finite).
    pub fn positive<T: Bounded + Default>(&mut self, key: &str, value: T, max: T) -> bool {
        self.above(key, value, None, T::default(), max)
    }

    /// `value` in `(floor, max]`, the floor another key's value when `floor_key` names it.
    pub fn above<T: Bounded>(
        &mut self,
        key: &str,
        value: T,
        floor_key: Option<&str>,
        floor: T,
        max: T,
    ) -> bool {
        let ok = value.is_finite_value() && floor < value && value <= max;
        let floor = match floor_key {
            Some(name) => format!("{name} = {floor}"),
            None => floor.to_string(),
        };
        self.expect(ok, key, value, format!("{} in ({floor}, {max}]", T::KIND))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Inner {
        rate_hz: f64,
    }

    impl Validate for Inner {
        fn check(&self, check: &mut Checker<'_>) {
            check.positive("rate_hz", self.rate_hz, 100.0);
        }
    }

    struct Outer {
        cells: u32,
        low: f32,
        high: f32,
        inner: Inner,
    }

    impl Validate for Outer {
        fn check(&self, check: &mut Checker<'_>) {
            check.range("cells", self.cells, 1, 1024);
            check.range("low", self.low, -1.0, 1.0);
            check.above("high", self.high, Some("low"), self.low, 2.0);
            check.table("inner", &self.inner);
        }
    }

    #[test]
    fn every_issue_is_collected_with_its_path_and_allowed_range() {
        let good = Outer {
            cells: 8,
            low: 0.0,
            high: 1.0,
            inner: Inner { rate_hz: 10.0 },
        };
        assert_eq!(good.validate_at("grid"), Ok(()));
        let bad = Outer {
            cells: 0,
            low: f32::NAN,
            high: 0.5,
            inner: Inner { rate_hz: 0.0 },
        };
        let issues = bad.validate_at("grid").unwrap_err();
        assert_eq!(
            issues.keys(),
            ["grid.cells", "grid.low", "grid.high", "grid.inner.rate_hz"]
        );
        let text: Vec<String> = issues.iter().map(ToString::to_string).collect();
        assert_eq!(
            text,
            [
                "grid.cells = 0: expected an integer in [1, 1024]",
                "grid.low = NaN: expected a finite number in [-1, 1]",
                "grid.high = 0.5: expected a finite number in (low = NaN, 2]",
                "grid.inner.rate_hz = 0: expected a finite number in (0, 100]",
            ]
        );
        // At the top level the keys stand alone.
        assert_eq!(bad.inner.validate().unwrap_err().keys(), ["rate_hz"]);
    }
}
