//! Tests of the meaning check: the table of real instruction patterns in
//! `meaning_cases.tsv` (with its parser), the dataset's say in which nouns are synonyms, the
//! hints for the model, and the reading of vocabulary files.

use super::{Category, DEFAULT_VOCABULARY, MeaningCheck, Rejection, Vocabulary, VocabularyError};

/// The table of (vocabulary, original, candidate, expected outcome) cases.
const CASES: &str = include_str!("meaning_cases.tsv");

/// The first line of the table that is not a comment.
const HEADER: &str = "vocabulary\toriginal\tcandidate\texpected\tcomment";

/// The synthetic world's instruction vocabulary (cup and mug are different kinds there).
fn sim_vocabulary() -> Vocabulary {
    Vocabulary::embedded().for_dataset([
        "put the red cup in the sink",
        "move the blue plate next to the blue cup",
        "stack the white mug on the purple block",
        "push the green apple to the right",
        "take the yellow bowl out of the drawer",
        "turn on the left burner",
        "flip the pot upside down",
        "sweep the sponge to the front of the table",
        "put the corn on the cutting board",
        "move the towel next to the cloth",
        "move the ladle next to the white bowl",
        "move the white bottle next to the green cup",
        "stack the mug on the purple block",
        "take the plate off the shelf",
        "push the green bowl to the left",
    ])
}

/// BridgeData-style instructions (no cup/mug clash).
fn bridge_vocabulary() -> Vocabulary {
    Vocabulary::embedded().for_dataset([
        "put the spoon in the pot",
        "open the microwave",
        "move the cloth to the left of the stove",
        "take the plate off the shelf",
        "put the mug on the plate",
        "put corn in pot which is in sink",
        "close the drawer",
        "flip the mug upright",
        "push the green bowl to the left",
        "move the ladle next to the white bowl",
        "push the green apple to the right",
    ])
}

/// Which dataset's vocabulary a case is checked under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dataset {
    /// [`sim_vocabulary`].
    Sim,
    /// [`bridge_vocabulary`].
    Bridge,
}

/// One row of `meaning_cases.tsv`.
#[derive(Debug)]
struct Case<'a> {
    /// Its line in the file, from 1.
    line: usize,
    dataset: Dataset,
    original: &'a str,
    candidate: &'a str,
    /// `None`: accepted; else the [`Rejection::name`] of the reason.
    expected: Option<&'a str>,
    /// Where the case comes from (reported with a failure).
    comment: &'a str,
}

/// The cases of a table in the layout of `meaning_cases.tsv`: `#` lines and blank lines
/// skipped, then [`HEADER`], then one tab-separated case a line.
///
/// # Panics
/// On a malformed line, naming its line number.
fn parse_cases(text: &str) -> Vec<Case<'_>> {
    let mut cases = Vec::new();
    let mut header = false;
    for (index, row) in text.lines().enumerate() {
        let line = index + 1;
        if row.trim().is_empty() || row.starts_with('#') {
            continue;
        }
        if !header {
            assert_eq!(
                row, HEADER,
                "meaning_cases.tsv line {line}: the header must be {HEADER:?}"
            );
            header = true;
            continue;
        }
        let fields: Vec<&str> = row.split('\t').collect();
        let [dataset, original, candidate, expected, comment] = fields[..] else {
            panic!(
                "meaning_cases.tsv line {line}: {} fields, want 5 \
                 (vocabulary, original, candidate, expected, comment): {row:?}",
                fields.len()
            );
        };
        let dataset = match dataset {
            "sim" => Dataset::Sim,
            "bridge" => Dataset::Bridge,
            other => {
                panic!("meaning_cases.tsv line {line}: vocabulary {other:?}, want sim or bridge")
            }
        };
        assert!(
            !original.is_empty() && !candidate.is_empty(),
            "meaning_cases.tsv line {line}: empty original or candidate"
        );
        assert!(
            !expected.is_empty() && expected.trim() == expected,
            "meaning_cases.tsv line {line}: expected {expected:?}, want ok or a reason's name"
        );
        cases.push(Case {
            line,
            dataset,
            original,
            candidate,
            expected: (expected != "ok").then_some(expected),
            comment,
        });
    }
    assert!(header, "meaning_cases.tsv: no header line {HEADER:?}");
    cases
}

/// At least 60 cases, half each way, from the synthetic world's and BridgeData's
/// instruction patterns and the replies of a real small model; every failing row reported.
#[test]
fn the_table_of_real_instruction_patterns() {
    let (sim, bridge) = (sim_vocabulary(), bridge_vocabulary());
    let cases = parse_cases(CASES);
    let accepted = cases.iter().filter(|c| c.expected.is_none()).count();
    assert!(cases.len() >= 60, "{} rows", cases.len());
    assert_eq!(accepted * 2, cases.len(), "half accepted, half rejected");
    let mut wrong = Vec::new();
    for case in &cases {
        let vocabulary = match case.dataset {
            Dataset::Sim => &sim,
            Dataset::Bridge => &bridge,
        };
        let got = MeaningCheck::new(case.original, vocabulary)
            .check(case.candidate)
            .err()
            .map(|r| r.name());
        if got.as_deref() != case.expected {
            wrong.push(format!(
                "line {}: {:?} -> {:?}: expected {}, got {} ({})",
                case.line,
                case.original,
                case.candidate,
                case.expected.unwrap_or("ok"),
                got.as_deref().unwrap_or("ok"),
                case.comment,
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "{} of {} rows of meaning_cases.tsv wrong:\n{}",
        wrong.len(),
        cases.len(),
        wrong.join("\n")
    );
}

#[test]
fn the_case_table_reads_every_field() {
    let text = "# a comment\n\n\
                vocabulary\toriginal\tcandidate\texpected\tcomment\n\
                sim\topen the drawer\tpull the drawer open\tok\tby hand\n\
                bridge\tclose the drawer\topen the drawer\tantonym\t\n";
    let cases = parse_cases(text);
    assert_eq!(cases.len(), 2);
    assert_eq!(cases[0].line, 4);
    assert_eq!(cases[0].dataset, Dataset::Sim);
    assert_eq!(cases[0].original, "open the drawer");
    assert_eq!(cases[0].candidate, "pull the drawer open");
    assert_eq!(cases[0].expected, None);
    assert_eq!(cases[0].comment, "by hand");
    assert_eq!(cases[1].line, 5);
    assert_eq!(cases[1].dataset, Dataset::Bridge);
    assert_eq!(cases[1].expected, Some("antonym"));
    assert_eq!(cases[1].comment, "");
}

#[test]
#[should_panic(expected = "meaning_cases.tsv line 3: 4 fields")]
fn a_malformed_case_names_its_line() {
    parse_cases(
        "vocabulary\toriginal\tcandidate\texpected\tcomment\n\
         sim\topen the drawer\tpull the drawer open\tok\tfine\n\
         sim\topen the drawer\tpull the drawer open\tok\n",
    );
}

#[test]
fn the_dataset_decides_which_nouns_are_synonyms() {
    // Block and cube are synonyms, unless the dataset uses both (for different things).
    let original = "stack the red block on the blue block";
    let candidate = "pile the red cube on the blue block";
    let one = Vocabulary::embedded().for_dataset([original, "put the block in the tray"]);
    assert_eq!(MeaningCheck::new(original, &one).check(candidate), Ok(()));
    let both = Vocabulary::embedded().for_dataset([original, "put the cube in the tray"]);
    assert_eq!(
        MeaningCheck::new(original, &both).check(candidate),
        Err(Rejection::Added {
            category: Category::Object,
            word: "cube".into()
        })
    );
    // Cup and mug, towel and cloth: different kinds in the synthetic world, never
    // synonyms by default.
    let embedded = Vocabulary::embedded();
    let sim = MeaningCheck::new("move the blue plate next to the blue cup", &embedded);
    assert_eq!(
        sim.check("move the blue plate next to the blue mug"),
        Err(Rejection::Missing {
            category: Category::Object,
            word: "cup".into()
        })
    );
}

#[test]
fn reasons_become_hints_for_the_model() {
    let bridge = bridge_vocabulary();
    let check = MeaningCheck::new("push the green bowl to the left", &bridge);
    let r = check.check("push the bowl to the left").unwrap_err();
    assert_eq!(r.hint(), "keep the colour 'green'");
    let r = check.check("push the green bowl to the right").unwrap_err();
    assert_eq!(r.hint(), "keep 'left'; never say 'right'");
    assert_eq!(
        check.check("1. 2. 3.").unwrap_err().hint(),
        "write each instruction in words; do not number the items"
    );
}

#[test]
fn a_vocabulary_file_is_checked_when_read() {
    assert!(Vocabulary::parse(DEFAULT_VOCABULARY).is_ok());
    let broken = DEFAULT_VOCABULARY.replace("[\"push\", \"pull\"]", "[\"push\", \"yeet\"]");
    let error = Vocabulary::parse(&broken).unwrap_err();
    assert!(error.to_string().contains("yeet"), "{error}");
    assert!(
        matches!(&error, VocabularyError::UnknownAntonym { word } if word == "yeet"),
        "{error:?}"
    );
    assert!(matches!(
        Vocabulary::parse("colours = 3"),
        Err(VocabularyError::Toml(_))
    ));
}

#[test]
fn a_vocabulary_form_has_one_to_six_words() {
    let empty = DEFAULT_VOCABULARY.replace("red = [\"red\"]", "red = [\"red\", \"\"]");
    assert_ne!(empty, DEFAULT_VOCABULARY, "the file still has the red line");
    let error = Vocabulary::parse(&empty).unwrap_err();
    assert!(
        matches!(&error, VocabularyError::FormLength { form } if form.is_empty()),
        "{error:?}"
    );
    assert_eq!(error.to_string(), "form \"\" must have 1 to 6 words");
}
