//! The one config-issue type and the one validation trait every config table implements.

use std::fmt;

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
    pub fn new(
        key: impl Into<String>,
        value: impl fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// An issue whose `allowed` reads "expected `what`".
    pub fn expected(
        key: impl Into<String>,
        value: impl fmt::Display,
        what: impl fmt::Display,
    ) -> Self {
        Self::new(key, value, format!("expected {what}"))
    }

    /// Prefixes the key with the path of the enclosing table, e.g. `fx` -> `depth.fx`.
    pub fn within(mut self, parent: &str) -> Self {
        if !parent.is_empty() {
            self.key = format!("{parent}.{}", self.key);
        }
        self
    }
}

/// Every issue found, reported together so a user fixes them in one pass.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ConfigIssues(pub Vec<ConfigIssue>);

impl fmt::Display for ConfigIssues {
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

/// A config table that checks its own values.
pub trait Validate {
    /// Pushes the problems of this table onto `issues`, keys under `at` (where the table sits
    /// in the file).
    fn check(&self, at: &str, issues: &mut Vec<ConfigIssue>);

    /// Every problem, keys under `at`.
    fn validate_at(&self, at: &str) -> Result<(), ConfigIssues> {
        let mut issues = Vec::new();
        self.check(at, &mut issues);
        match issues.is_empty() {
            true => Ok(()),
            false => Err(ConfigIssues(issues)),
        }
    }
}

/// Adapts a validator that stops at its first problem (most module tables).
pub fn first_issue(at: &str, result: Result<(), ConfigIssue>, issues: &mut Vec<ConfigIssue>) {
    if let Err(issue) = result {
        issues.push(issue.within(at));
    }
}
