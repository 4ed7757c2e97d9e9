//! Progress of long runs (training, the ablation), reported to whoever draws it: the
//! library never draws; the command line turns these calls into a progress bar.

/// Receives the progress of a long run. Every method has an empty default, so an
/// implementation picks what it shows.
pub trait Progress: Send + Sync {
    /// The number of units of the whole run (steps, or variants and evaluations).
    fn set_length(&self, _len: u64) {}
    /// Units done so far.
    fn set_position(&self, _position: u64) {}
    /// One more unit done.
    fn inc(&self, _units: u64) {}
    /// A short status (the current loss, what is being evaluated).
    fn set_message(&self, _message: String) {}
    /// A line worth keeping above the bar (a validation result, a finished variant).
    fn println(&self, _line: String) {}
    /// The run is over.
    fn finish(&self) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {}
