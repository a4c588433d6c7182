//! [`Progress`]: the one shape of progress callbacks across grifdata's libraries. A front end
//! implements it once (the CLI: an indicatif bar) and every stage reports through it.

/// Progress of a long operation. Every method has an empty default, so an implementation
/// shows only what it wants; libraries call them from any thread.
pub trait Progress: Sync {
    /// A stage of `total` units starts (`total` 0 when unknown): "reading" bytes, "steps".
    fn stage(&self, _name: &str, _total: u64) {}
    /// `done` units of the current stage are finished (an absolute count, not a delta).
    fn set_done(&self, _done: u64) {}
    /// A short status shown beside the bar (the loss, the current cell); replaces the last.
    fn status(&self, _text: &str) {}
    /// A line worth keeping above the bar (an evaluation result, a skipped cell).
    fn line(&self, _text: &str) {}
}

/// Shows nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}

/// Shows nothing (for tests and benchmarks: `&()`).
impl Progress for () {}

/// Counts finished units reported from several threads and passes the total on, for work
/// done in parallel in no fixed order.
pub struct Counter<'a> {
    progress: &'a dyn Progress,
    done: std::sync::atomic::AtomicU64,
}

impl<'a> Counter<'a> {
    /// Starts stage `name` of `total` units on `progress`.
    pub fn start(progress: &'a dyn Progress, name: &str, total: u64) -> Self {
        progress.stage(name, total);
        Self {
            progress,
            done: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// `units` more are finished.
    pub fn add(&self, units: u64) {
        let done = self
            .done
            .fetch_add(units, std::sync::atomic::Ordering::Relaxed)
            + units;
        self.progress.set_done(done);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[derive(Default)]
    struct Record(Mutex<Vec<String>>);

    impl Progress for Record {
        fn stage(&self, name: &str, total: u64) {
            self.0.lock().unwrap().push(format!("{name}/{total}"));
        }
        fn set_done(&self, done: u64) {
            self.0.lock().unwrap().push(done.to_string());
        }
    }

    #[test]
    fn a_counter_reports_running_totals() {
        let record = Record::default();
        let counter = Counter::start(&record, "episodes", 5);
        counter.add(2);
        counter.add(3);
        assert_eq!(*record.0.lock().unwrap(), ["episodes/5", "2", "5"]);
    }
}
