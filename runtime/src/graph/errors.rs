//! How problems in a graph are reported: each with its file and `file:line:col` in the graph's text, and a
//! "did you mean" for a misspelt name.

use std::fmt;

use super::Graph;

/// A problem found while loading or validating a graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphError {
    pub file: String,
    pub line: usize,
    pub col: usize,
    pub message: String,
}

impl fmt::Display for GraphError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file, self.line, self.col, self.message
            )
        } else {
            write!(f, "{}: {}", self.file, self.message)
        }
    }
}

/// All problems found in a graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GraphErrors(pub Vec<GraphError>);

impl fmt::Display for GraphErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for GraphErrors {}

impl Graph {
    fn file_name(&self) -> String {
        self.file
            .as_ref()
            .map_or_else(|| "<graph>".to_string(), |f| f.display().to_string())
    }

    /// An error located at the first occurrence of `needles[last]` after the previous needles, in order.
    pub(crate) fn error_at(&self, needles: &[&str], message: String) -> GraphError {
        let (line, col) = self
            .source
            .as_deref()
            .map_or((0, 0), |s| locate(s, needles));
        GraphError {
            file: self.file_name(),
            line,
            col,
            message,
        }
    }
}

/// 1-based (line, col) of the last needle, each searched after the previous one; (0, 0) if not found.
pub(super) fn locate(text: &str, needles: &[&str]) -> (usize, usize) {
    let mut pos = 0;
    let mut found = None;
    for n in needles {
        match text[pos..].find(n) {
            Some(i) => {
                found = Some(pos + i);
                pos += i + n.len();
            }
            None => break,
        }
    }
    let Some(at) = found else { return (0, 0) };
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let col = at - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

/// `", did you mean `x`?"` for the closest candidate within a small edit distance.
pub fn suggest<'a>(word: &str, candidates: impl Iterator<Item = &'a str>) -> String {
    let best = candidates
        .map(|c| (edit_distance(&word.to_lowercase(), &c.to_lowercase()), c))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, c)) if d <= (word.len() / 3).max(2) => format!(", did you mean `{c}`?"),
        _ => String::new(),
    }
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}
