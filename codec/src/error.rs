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
    /// An MCAP record is corrupt or unreadable; `offset` is the byte where the reader was
    /// (the summary, or the chunk being read).
    #[error("MCAP: corrupt input at byte {offset}: {source}")]
    Mcap {
        /// Byte offset of the record (or the summary position).
        offset: u64,
        /// What the `mcap` crate found.
        #[source]
        source: ::mcap::McapError,
    },
    /// The MCAP file's topics do not fit what was asked.
    #[error("MCAP: {0}")]
    Topic(#[from] crate::mcap::TopicError),
    /// A message of an MCAP topic is not the message its schema says (decoded by a crate
    /// above this one, whose error is the source).
    #[error("MCAP: {topic}: a message logged at {log_time_ns} ns does not decode: {source}")]
    Message {
        /// The topic.
        topic: String,
        /// The message's log time, nanoseconds.
        log_time_ns: u64,
        /// What the decoder found.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The caller's arguments are invalid (an output slice of the wrong length, ...).
    #[error("invalid argument: {0}")]
    Invalid(String),
}
