//! The error of a state check: what is wrong in a deserialised tracer or sampler
//! (a damaged or forged checkpoint). Its own module because both the tracer and
//! the sampler it owns check their state with it.

/// What is wrong in a deserialised tracer (a damaged or forged checkpoint): the
/// field and why it cannot be resumed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{field}` {problem}")]
pub struct StateError {
    pub field: String,
    pub problem: String,
}

impl StateError {
    pub fn new(field: impl Into<String>, problem: impl Into<String>) -> StateError {
        StateError { field: field.into(), problem: problem.into() }
    }
}
