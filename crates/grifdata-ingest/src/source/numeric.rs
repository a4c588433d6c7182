//! The numeric parts of a log's episodes (the state, recorded commands): one mapped topic
//! each, read positionally or by name.
//!
//! A topic whose messages name every value (a `JointState` with one `name` per position) is
//! read **by name**. Several publishers often share such a topic (an arm and its gripper
//! driver, the two arms of a bimanual rig), and a driver may publish the same joints in
//! another order. So the topic's components are the union of the names its messages carry
//! (or the recipe's `names`, in that order), and every name is its own stream: each
//! component takes the latest message that carries its name, with zero-order hold and
//! staleness per name (`align` sees one 1-D stream per name). A message is never matched to
//! another by its length. Any other topic (a pose, a twist, an array) is positional: its
//! first message fixes the width and the names.
//!
//! The scan takes a [`Census`] of each named topic over its first [`CENSUS_WINDOW_NANOS`] of
//! log time: the names and which publisher carried each, for the run-wide layout and
//! `--print-config`.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;

use crate::align::NumericStream;
use crate::cdr::RosMessage;
use crate::recipe::StreamTopic;
use crate::skip::Skip;

/// How long after a named topic's first message the scan keeps counting its names: long
/// enough for a slow driver (a gripper at 1 Hz) to have spoken twice.
pub(crate) const CENSUS_WINDOW_NANOS: u64 = 2_000_000_000;

/// One message's values as a part reads them (scaled as the recipe says).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reading {
    /// The values.
    pub(crate) values: Vec<f64>,
    /// One name per value: the message's own, the recipe's, or the type's defaults.
    pub(crate) names: Vec<String>,
    /// Whether the message itself names every value (unique, non-empty names).
    pub(crate) named: bool,
}

/// The values of a numeric message under `spec`, or `None` for a message of no numeric type.
pub(crate) fn reading(message: &RosMessage, spec: &StreamTopic) -> Option<Reading> {
    let stem = spec
        .topic
        .rsplit('/')
        .find(|s| !s.is_empty())
        .unwrap_or("value");
    let (values, default_names) = message.values(spec.field.as_deref(), stem)?;
    let scale = spec.scale.unwrap_or(1.0);
    let values: Vec<f64> = values.into_iter().map(|v| v * scale).collect();
    if let RosMessage::JointState { names, .. } = message
        && !names.is_empty()
        && unique(names)
    {
        if values.is_empty() {
            // Names without values for the mapped field (a driver that publishes only
            // efforts): nothing to place.
            return Some(Reading {
                values,
                names: Vec::new(),
                named: true,
            });
        }
        if names.len() == values.len() {
            return Some(Reading {
                values,
                names: names.clone(),
                named: true,
            });
        }
    }
    let names = spec.names.clone().unwrap_or(default_names);
    Some(Reading {
        values,
        names,
        named: false,
    })
}

fn unique(names: &[String]) -> bool {
    let set: BTreeSet<&String> = names.iter().collect();
    set.len() == names.len() && names.iter().all(|n| !n.trim().is_empty())
}

/// The 1-D stream of one name of a topic read by name.
fn named_stream(topic: &str, name: &str) -> NumericStream {
    NumericStream {
        topic: format!("{topic} [{name}]"),
        samples: Vec::new(),
        width: 1,
    }
}

/// One mapped numeric topic within one episode.
pub(crate) struct Part {
    topic: String,
    kind: Kind,
}

enum Kind {
    /// No message yet.
    Unset,
    /// The first message fixed the width and the names.
    Positional {
        names: Vec<String>,
        stream: NumericStream,
    },
    /// One stream per name.
    Named {
        streams: Vec<(String, NumericStream)>,
        index: HashMap<String, usize>,
        /// The recipe listed the names: other names are left out (and said so).
        fixed: bool,
        left_out: BTreeSet<String>,
    },
}

/// What a part holds at the end of an episode.
pub(crate) struct Finished {
    /// Component names, in the part's order.
    pub(crate) names: Vec<String>,
    /// The streams, one per name for a named part, one in all for a positional one.
    pub(crate) streams: Vec<NumericStream>,
    /// Names its messages carried that the recipe's `names` leave out.
    pub(crate) left_out: Vec<String>,
}

impl Part {
    /// A part for `spec`, before any message.
    pub(crate) fn new(spec: &StreamTopic) -> Self {
        Self {
            topic: spec.topic.clone(),
            kind: Kind::Unset,
        }
    }

    /// Takes one message's reading, stamped `stamp` (ns).
    ///
    /// # Errors
    /// A positional topic whose width changes, or a named topic with a message that does
    /// not name its values: the episode cannot be read right.
    pub(crate) fn push(
        &mut self,
        spec: &StreamTopic,
        reading: Reading,
        stamp: i64,
    ) -> Result<(), Skip> {
        if matches!(self.kind, Kind::Unset) {
            self.kind = if reading.named {
                let mut streams = Vec::new();
                let mut index = HashMap::new();
                if let Some(names) = &spec.names {
                    for name in names {
                        index.insert(name.clone(), streams.len());
                        streams.push((name.clone(), named_stream(&self.topic, name)));
                    }
                }
                Kind::Named {
                    streams,
                    index,
                    fixed: spec.names.is_some(),
                    left_out: BTreeSet::new(),
                }
            } else {
                Kind::Positional {
                    stream: NumericStream {
                        topic: self.topic.clone(),
                        samples: Vec::new(),
                        width: reading.values.len(),
                    },
                    names: reading.names.clone(),
                }
            };
        }
        let topic = self.topic.clone();
        match &mut self.kind {
            Kind::Unset => unreachable!("set above"),
            Kind::Positional { stream, .. } => {
                if reading.values.len() != stream.width {
                    return Err(Skip::WidthChanges {
                        topic,
                        from: stream.width,
                        to: reading.values.len(),
                    });
                }
                stream.samples.push((stamp, reading.values));
            }
            Kind::Named {
                streams,
                index,
                fixed,
                left_out,
            } => {
                if !reading.named {
                    return Err(Skip::UnnamedValues {
                        topic,
                        values: reading.values.len(),
                    });
                }
                for (name, value) in reading.names.into_iter().zip(reading.values) {
                    let at = match index.get(&name) {
                        Some(&at) => at,
                        None if *fixed => {
                            left_out.insert(name);
                            continue;
                        }
                        None => {
                            let stream = named_stream(&topic, &name);
                            index.insert(name.clone(), streams.len());
                            streams.push((name, stream));
                            streams.len() - 1
                        }
                    };
                    streams[at].1.samples.push((stamp, vec![value]));
                }
            }
        }
        Ok(())
    }

    /// The part's names and streams. A part that saw no message is one empty stream (the
    /// alignment names the silent topic); a recipe name no message carried is an empty
    /// stream of its own.
    pub(crate) fn finish(self, spec: &StreamTopic) -> Finished {
        match self.kind {
            Kind::Unset => Finished {
                names: spec.names.clone().unwrap_or_default(),
                streams: vec![NumericStream {
                    topic: self.topic,
                    samples: Vec::new(),
                    width: 0,
                }],
                left_out: Vec::new(),
            },
            Kind::Positional { names, stream } => Finished {
                names,
                streams: vec![stream],
                left_out: Vec::new(),
            },
            Kind::Named {
                streams, left_out, ..
            } => {
                let (names, streams) = streams.into_iter().unzip();
                Finished {
                    names,
                    streams,
                    left_out: left_out.into_iter().collect(),
                }
            }
        }
    }
}

/// The names of one mapped topic over the start of a log, and who published them.
#[derive(Debug, Default, Clone)]
pub(crate) struct Census {
    first_log_time: Option<u64>,
    named: bool,
    /// Positional: the first message's names.
    positional: Option<Vec<String>>,
    /// Named: every name in order of first appearance, with its publisher's index.
    names: Vec<(String, usize)>,
    publishers: Vec<Publisher>,
    messages: u64,
}

/// Messages that carry one set of names together (or one ROS 1 caller id).
#[derive(Debug, Clone)]
struct Publisher {
    /// The recorder's name of the publisher, where the log has one (ROS 1 `callerid`).
    caller: Option<String>,
    names: BTreeSet<String>,
    messages: u64,
}

impl Census {
    /// Counts one message, logged at `log_time`, from `caller` where the log names it.
    pub(crate) fn take(&mut self, reading: &Reading, log_time: u64, caller: Option<&str>) {
        self.first_log_time.get_or_insert(log_time);
        self.messages += 1;
        if self.messages == 1 {
            self.named = reading.named;
            if !reading.named {
                self.positional = Some(reading.names.clone());
            }
        }
        if !self.named || !reading.named || reading.names.is_empty() {
            return;
        }
        let set: BTreeSet<String> = reading.names.iter().cloned().collect();
        let found = self
            .publishers
            .iter()
            .position(|p| match (caller, &p.caller) {
                (Some(c), Some(pc)) => c == pc,
                _ => p.names == set,
            });
        let publisher = if let Some(i) = found {
            self.publishers[i].names.extend(set);
            i
        } else {
            self.publishers.push(Publisher {
                caller: caller.map(str::to_owned),
                names: set,
                messages: 0,
            });
            self.publishers.len() - 1
        };
        self.publishers[publisher].messages += 1;
        for name in &reading.names {
            if !self.names.iter().any(|(n, _)| n == name) {
                self.names.push((name.clone(), publisher));
            }
        }
    }

    /// Whether the census has seen enough at `log_time`: a positional topic's first
    /// message, a named topic's first [`CENSUS_WINDOW_NANOS`].
    pub(crate) fn complete_at(&self, log_time: u64) -> bool {
        match self.first_log_time {
            None => false,
            Some(_) if !self.named => true,
            Some(first) => log_time >= first.saturating_add(CENSUS_WINDOW_NANOS),
        }
    }

    /// Whether any message was counted.
    pub(crate) fn seen(&self) -> bool {
        self.messages > 0
    }

    /// The component names the part will have: the recipe's for a named topic that lists
    /// them, else the names seen.
    pub(crate) fn names(&self, spec: &StreamTopic) -> Vec<String> {
        if self.named {
            spec.names
                .clone()
                .unwrap_or_else(|| self.names.iter().map(|(n, _)| n.clone()).collect())
        } else {
            self.positional.clone().unwrap_or_default()
        }
    }

    /// Where each component of a named topic comes from, in words (`None` for a positional
    /// topic: its components are its type's).
    pub(crate) fn describe(&self, spec: &StreamTopic) -> Option<String> {
        if !self.named {
            return None;
        }
        let mut groups: BTreeMap<usize, Vec<&str>> = BTreeMap::new();
        for (name, publisher) in &self.names {
            groups.entry(*publisher).or_default().push(name);
        }
        let publisher_name = |i: usize| -> String {
            let p = &self.publishers[i];
            match &p.caller {
                Some(caller) => format!("publisher {caller}"),
                None => format!("publisher {} (messages naming {})", i + 1, p.names.len()),
            }
        };
        let mut parts: Vec<String> = groups
            .iter()
            .map(|(i, names)| format!("[{}] from {}", names.join(", "), publisher_name(*i)))
            .collect();
        let seen: BTreeSet<&str> = self.names.iter().map(|(n, _)| n.as_str()).collect();
        let mut tail = String::new();
        if let Some(wanted) = &spec.names {
            let missing: Vec<&str> = wanted
                .iter()
                .map(String::as_str)
                .filter(|n| !seen.contains(n))
                .collect();
            let left: Vec<&str> = seen
                .iter()
                .copied()
                .filter(|n| !wanted.iter().any(|w| w == n))
                .collect();
            tail = format!("; the recipe's names [{}] select them", wanted.join(", "));
            if !missing.is_empty() {
                let _ = write!(
                    tail,
                    " (not seen in the first {} s: {})",
                    CENSUS_WINDOW_NANOS / 1_000_000_000,
                    missing.join(", ")
                );
            }
            if !left.is_empty() {
                let _ = write!(tail, ", leaving out {}", left.join(", "));
            }
        }
        if parts.is_empty() {
            parts.push("no values named yet".into());
        }
        Some(format!(
            "{} components by name: {}{tail}",
            self.names
                .len()
                .max(spec.names.as_ref().map_or(0, Vec::len)),
            parts.join("; ")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joints(names: &[&str], position: &[f64]) -> RosMessage {
        RosMessage::JointState {
            stamp_nanos: 0,
            names: names.iter().map(|n| (*n).to_owned()).collect(),
            position: position.to_vec(),
            velocity: Vec::new(),
            effort: Vec::new(),
        }
    }

    fn spec(names: Option<&[&str]>) -> StreamTopic {
        StreamTopic {
            names: names.map(|n| n.iter().map(|s| (*s).to_owned()).collect()),
            ..StreamTopic::topic("/joint_states")
        }
    }

    fn push(part: &mut Part, spec: &StreamTopic, message: &RosMessage, stamp: i64) {
        part.push(spec, reading(message, spec).unwrap(), stamp)
            .unwrap();
    }

    #[test]
    fn two_publishers_make_one_state_with_every_name_and_a_reordered_message_lands_by_name() {
        let spec = spec(None);
        let mut part = Part::new(&spec);
        push(&mut part, &spec, &joints(&["l1", "l2"], &[1.0, 2.0]), 0);
        push(&mut part, &spec, &joints(&["r1", "r2"], &[3.0, 4.0]), 5);
        // The left driver again, its joints in the other order.
        push(&mut part, &spec, &joints(&["l2", "l1"], &[20.0, 10.0]), 10);
        let done = part.finish(&spec);
        assert_eq!(done.names, ["l1", "l2", "r1", "r2"]);
        let samples: Vec<&Vec<(i64, Vec<f64>)>> = done.streams.iter().map(|s| &s.samples).collect();
        assert_eq!(samples[0], &vec![(0, vec![1.0]), (10, vec![10.0])]);
        assert_eq!(samples[1], &vec![(0, vec![2.0]), (10, vec![20.0])]);
        assert_eq!(samples[2], &vec![(5, vec![3.0])]);
        assert_eq!(done.streams[3].topic, "/joint_states [r2]");
    }

    #[test]
    fn the_recipes_names_select_and_order_and_what_they_leave_out_is_listed() {
        let spec = spec(Some(&["r1", "l1", "g"]));
        let mut part = Part::new(&spec);
        push(&mut part, &spec, &joints(&["l1", "l2"], &[1.0, 2.0]), 0);
        push(&mut part, &spec, &joints(&["r1"], &[3.0]), 1);
        let done = part.finish(&spec);
        assert_eq!(done.names, ["r1", "l1", "g"]);
        assert_eq!(done.streams[0].samples, vec![(1, vec![3.0])]);
        assert_eq!(done.streams[1].samples, vec![(0, vec![1.0])]);
        // A recipe name no message carried: an empty stream, which the alignment names.
        assert!(done.streams[2].samples.is_empty());
        assert_eq!(done.left_out, ["l2"]);
    }

    #[test]
    fn a_positional_topic_still_refuses_a_width_change_and_a_named_one_an_unnamed_message() {
        let array = spec(None);
        let mut part = Part::new(&array);
        let unnamed = |n: usize| RosMessage::Float64Array {
            values: vec![0.5; n],
            labels: Vec::new(),
        };
        push(&mut part, &array, &unnamed(2), 0);
        let err = part
            .push(&array, reading(&unnamed(3), &array).unwrap(), 1)
            .unwrap_err();
        assert!(matches!(err, Skip::WidthChanges { from: 2, to: 3, .. }));

        let mut part = Part::new(&array);
        push(&mut part, &array, &joints(&["a", "b"], &[1.0, 2.0]), 0);
        // Two values under one name: nothing says which is which.
        let bad = joints(&["a"], &[1.0, 2.0]);
        let err = part
            .push(&array, reading(&bad, &array).unwrap(), 1)
            .unwrap_err();
        assert!(matches!(err, Skip::UnnamedValues { values: 2, .. }));
    }

    #[test]
    fn the_census_groups_names_by_publisher_and_waits_its_window() {
        let spec = spec(None);
        let mut census = Census::default();
        let take = |c: &mut Census, m: &RosMessage, t: u64| {
            c.take(&reading(m, &spec).unwrap(), t, None);
        };
        take(&mut census, &joints(&["l1", "l2"], &[0.0, 0.0]), 100);
        assert!(!census.complete_at(100 + CENSUS_WINDOW_NANOS - 1));
        take(&mut census, &joints(&["g"], &[0.0]), 200);
        take(&mut census, &joints(&["l2", "l1"], &[0.0, 0.0]), 300);
        assert!(census.complete_at(100 + CENSUS_WINDOW_NANOS));
        assert_eq!(census.names(&spec), ["l1", "l2", "g"]);
        let words = census.describe(&spec).unwrap();
        assert!(
            words.contains("[l1, l2] from publisher 1 (messages naming 2)")
                && words.contains("[g] from publisher 2 (messages naming 1)"),
            "{words}"
        );
    }
}
