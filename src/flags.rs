//! The CLI's names for what the libraries describe: an option field becomes its flag, and a
//! typed condition gets the flag that resolves it. Libraries never name flags (a test greps
//! them); this module is the one place that does.

use grifdata_format::BadOption;

/// Option fields whose flag is not the field's name in kebab case.
const RENAMED: &[(&str, &str)] = &[("max_rounds", "--rounds")];

/// The command-line flag of a library option field (`batch_size` -> `--batch-size`).
pub fn flag(option: &str) -> String {
    RENAMED
        .iter()
        .find(|(field, _)| *field == option)
        .map_or_else(
            || format!("--{}", option.replace('_', "-")),
            |(_, f)| (*f).to_owned(),
        )
}

/// The error chain on one line, with option fields named by their flags. A link that only
/// repeats the message of the error it wraps is printed once.
pub fn render(error: &anyhow::Error) -> String {
    let links: Vec<&(dyn std::error::Error + 'static)> = error.chain().collect();
    let mut parts = Vec::new();
    for (i, link) in links.iter().enumerate() {
        let text = link.to_string();
        if links
            .get(i + 1)
            .is_some_and(|next| next.to_string() == text)
        {
            continue;
        }
        if let Some(bad) = link.downcast_ref::<BadOption>() {
            parts.push(format!(
                "{} {}: {}",
                flag(bad.option),
                bad.value,
                bad.problem
            ));
        } else {
            parts.push(text);
        }
    }
    parts.join(": ")
}

/// `error` with the command's fix appended (`pass --force to replace it`).
pub fn with_fix(error: impl Into<anyhow::Error>, fix: &str) -> anyhow::Error {
    anyhow::anyhow!("{}; {fix}", render(&error.into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn option_fields_become_flags() {
        assert_eq!(flag("batch_size"), "--batch-size");
        assert_eq!(flag("holdout_fraction"), "--holdout-fraction");
        assert_eq!(flag("max_rounds"), "--rounds");
    }

    #[derive(Debug, thiserror::Error)]
    enum Wrapper {
        #[error("{0}")]
        Option(#[from] BadOption),
    }

    #[test]
    fn a_wrapped_bad_option_prints_once_with_its_flag() {
        let error = anyhow::Error::new(Wrapper::from(BadOption::new(
            "batch_size",
            1,
            "leaves no in-batch negatives",
        )))
        .context("plan budget 400");
        assert_eq!(
            render(&error),
            "plan budget 400: --batch-size 1: leaves no in-batch negatives"
        );
    }
}
