//! The error type of `minav-core`, shared by the pipeline loops and the traits.

use std::path::PathBuf;

/// A boxed error from a user's implementation of one of the traits.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in `minav-core`, and what a trait implementation reports.
///
/// User implementations of the traits return their own failures through
/// [`Error::Plugin`] (see [`Error::plugin`]), so their sources survive.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A configuration field holds a value outside its documented domain.
    #[error("invalid config: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// The field's name, as written in the config file.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What the value must be.
        reason: String,
    },
    /// An action component is NaN, infinite or outside [-1, 1].
    #[error("invalid action: {component} = {value} (each component must be finite and in [-1, 1])")]
    InvalidAction {
        /// `vx`, `vy` or `wz`.
        component: &'static str,
        /// The offending value.
        value: f32,
    },
    /// An input had the wrong shape or length.
    #[error("shape mismatch in {what}: expected {expected}, found {found}")]
    Shape {
        /// What was being checked (an argument or a file and field).
        what: String,
        /// The expected shape or length.
        expected: String,
        /// The shape or length found.
        found: String,
    },
    /// A value that must be finite was NaN or infinite.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// What was being checked.
        what: String,
        /// The flat index of the first bad value.
        index: usize,
    },
    /// An operating-system I/O error on a named path. The OS's reason is the error's
    /// [`source`](std::error::Error::source) (shown by `{:#}` with anyhow, or any error-chain
    /// reporter), not repeated in this message.
    #[error("I/O error on {}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file's bytes are not what its format says they must be.
    #[error("corrupt data in {} at byte {offset}: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The byte offset where the problem starts.
        offset: u64,
        /// What is wrong there.
        reason: String,
    },
    /// A dataset or recording is internally inconsistent.
    #[error("inconsistent dataset {}: {field}: {reason}", path.display())]
    Inconsistent {
        /// The file (or directory) holding the field.
        path: PathBuf,
        /// The field or array that is inconsistent.
        field: String,
        /// What is inconsistent.
        reason: String,
    },
    /// A `meta.json` names a schema or version this library does not read.
    #[error("unsupported schema in {}: found {found}, this library reads {expected}", path.display())]
    Schema {
        /// The `meta.json` file.
        path: PathBuf,
        /// The schema and version found.
        found: String,
        /// The schema and version supported.
        expected: String,
    },
    /// A JSON document could not be read or written. serde's reason (with its line and
    /// column) is part of this message and, unlike [`Error::Io`]'s, not also reported as the
    /// [`source`](std::error::Error::source), so an error-chain reporter shows it once.
    #[error("JSON error in {}: {reason}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde found wrong.
        reason: serde_json::Error,
    },
    /// An image could not be encoded or decoded.
    #[error("image codec error: {0}")]
    Image(String),
    /// A robot failed, stopped responding or refused a command.
    #[error("robot error: {0}")]
    Robot(String),
    /// The run was cancelled (for example by Ctrl-C) before it finished.
    #[error("cancelled: {0}")]
    Cancelled(String),
    /// An error from a user's implementation of a trait, with its source kept.
    #[error("{context}")]
    Plugin {
        /// What was being done when the implementation failed.
        context: String,
        /// The implementation's own error.
        #[source]
        source: BoxError,
    },
}

/// The result type of `minav-core`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Wraps a user implementation's error, keeping it as the source.
    pub fn plugin(context: impl Into<String>, source: impl Into<BoxError>) -> Self {
        Self::Plugin { context: context.into(), source: source.into() }
    }

    /// An [`Error::InvalidConfig`] for `field` holding `value`.
    pub fn config(field: &'static str, value: impl std::fmt::Debug, reason: impl Into<String>) -> Self {
        Self::InvalidConfig { field, value: format!("{value:?}"), reason: reason.into() }
    }

    /// An [`Error::Shape`].
    pub fn shape(what: impl Into<String>, expected: impl std::fmt::Display, found: impl std::fmt::Display) -> Self {
        Self::Shape { what: what.into(), expected: expected.to_string(), found: found.to_string() }
    }

    /// An [`Error::Io`] on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
}

/// Checks that every value is finite; names `what` and the first bad index otherwise.
///
/// # Errors
///
/// [`Error::NonFinite`] at the first NaN or infinity.
pub fn ensure_finite(what: &str, values: &[f32]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Error::NonFinite { what: what.to_owned(), index }),
        None => Ok(()),
    }
}
