//! Why an evaluation could not be made: typed, so the command can say which file and line is at fault.

use std::path::PathBuf;

/// Everything that can go wrong turning traces into results.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A trace line is not a trace record.
    #[error("{path}:{line}: not a trace record: {message}")]
    TraceLine {
        /// The trace file.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A results file (judge.json, experiment.json) is not what it should be.
    #[error("{path}: {message}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// The directory holds no trace.
    #[error("{dir}: no trace.jsonl below it (is this a run or an experiment directory?)")]
    NoTraces {
        /// The directory searched.
        dir: PathBuf,
    },
    /// The judge has nothing to compare.
    #[error("the judge needs activity sequences of at least two agent kinds in one setting; found {found}")]
    NothingToCompare {
        /// What was found, for the message.
        found: String,
    },
    /// Every comparison the judge was asked for had an answer out of format (after its re-ask): there is
    /// no result to write.
    #[error("the judge's answer was unusable in all {asked} comparisons ({reasons}); nothing to count")]
    NothingJudged {
        /// Comparisons asked for.
        asked: usize,
        /// What was wrong with the answers, each once.
        reasons: String,
    },
    /// The evaluator's model failed.
    #[error(transparent)]
    Llm(#[from] llm::LlmError),
    /// A figure could not be drawn.
    #[error("drawing {figure}: {message}")]
    Figure {
        /// Which figure.
        figure: String,
        /// What plotters said.
        message: String,
    },
    /// The live page could not be served or fed.
    #[error("live page: {0}")]
    Watch(String),
}

impl EvalError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }
}
