//! Errors of the codecs.

/// A file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// Reading or writing the underlying file failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes are not what the format says at `offset` (bytes from the start of the input).
    #[error("corrupt input at byte {offset}: {reason}")]
    Corrupt {
        /// Byte offset of the problem.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// The file uses a feature this crate does not read (named).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// The caller's arguments are invalid (an output slice of the wrong length, ...).
    #[error("invalid argument: {0}")]
    Invalid(String),
}
