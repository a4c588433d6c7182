//! [`BadOption`]: an option value that cannot work, shared by every stage's options.

use std::fmt::Display;

/// An option value that cannot work, named by the option's field in the library's options
/// struct (`batch_size`, `holdout_fraction`). Libraries describe the condition; a front end
/// names the option in its own terms: the CLI prints the flag (`--batch-size`), a script
/// binding would print its keyword. So no library message names a command-line flag.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{option} = {value}: {problem}")]
pub struct BadOption {
    /// The options field, in `snake_case`.
    pub option: &'static str,
    /// The value given, as text.
    pub value: String,
    /// What is wrong with it and what would work.
    pub problem: String,
}

impl BadOption {
    /// `option` set to `value` cannot work because of `problem`.
    #[must_use]
    pub fn new(option: &'static str, value: impl Display, problem: impl Into<String>) -> Self {
        Self {
            option,
            value: value.to_string(),
            problem: problem.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_field_its_value_and_the_problem() {
        let e = BadOption::new(
            "batch_size",
            1,
            "leaves no in-batch negatives; use at least 2",
        );
        assert_eq!(
            e.to_string(),
            "batch_size = 1: leaves no in-batch negatives; use at least 2"
        );
    }
}
