//! Training runs' curves for the `/ui/runs` viewer: the `metrics.jsonl` of the immediate
//! subfolders of one folder the operator names (`--runs-dir`), and nothing else on the disk.
//!
//! A run is named by its folder's name alone: one path component of `[A-Za-z0-9._-]`, not
//! starting with a dot, so `..`, `/` and hidden folders never name a run. The file's resolved
//! path must also lie under the runs folder's, so a symlink out of it is refused too.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::error::{clip, ApiError, Code};

/// The file of a run folder that is served.
pub const METRICS_FILE: &str = "metrics.jsonl";

/// Most runs one listing names (the first by name; `truncated` says more exist).
pub const MAX_LISTED_RUNS: usize = 1000;

/// Most lines one metrics reply carries; the client asks again from `next`.
pub const MAX_LINES_PER_REPLY: usize = 1000;

/// Most bytes of lines one metrics reply carries (and never more than the message limit).
pub const MAX_BYTES_PER_REPLY: usize = 1 << 20;

/// Longest run name, bytes (a file name's limit on common file systems).
const MAX_NAME_LEN: usize = 255;

/// The folder whose subfolders are runs.
#[derive(Debug, Clone)]
pub struct RunsDir {
    root: PathBuf,
}

/// Lines `from..next` of one run's metrics file.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsPage {
    pub from: usize,
    /// Each line parsed as JSON; a line that is not JSON, or alone longer than the byte bound,
    /// is `null`, so line numbers still count the file's lines.
    pub lines: Vec<Value>,
    /// Where the next request starts.
    pub next: usize,
    /// Whether the file held more complete lines than this reply carries.
    pub more: bool,
}

impl RunsDir {
    /// The runs folder `root`, which must exist and be a directory.
    pub fn new(root: &Path) -> anyhow::Result<Self> {
        let root = root
            .canonicalize()
            .map_err(|e| anyhow::anyhow!("--runs-dir {}: {e}", root.display()))?;
        anyhow::ensure!(
            root.is_dir(),
            "--runs-dir {} is not a directory",
            root.display()
        );
        Ok(Self { root })
    }

    /// The runs: subfolders holding a metrics file, by name, with the file's size.
    pub fn list(&self) -> Result<Value, ApiError> {
        let entries = std::fs::read_dir(&self.root)
            .map_err(|e| ApiError::new(Code::Internal, format!("reading the runs folder: {e}")))?;
        let mut names: Vec<String> = entries
            .filter_map(Result::ok)
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|name| is_run_name(name))
            .collect();
        names.sort();
        let mut runs = Vec::new();
        let mut truncated = false;
        for name in names {
            let Ok(path) = self.metrics_path(&name) else {
                continue;
            };
            let Ok(meta) = path.metadata() else {
                continue;
            };
            if runs.len() == MAX_LISTED_RUNS {
                truncated = true;
                break;
            }
            runs.push(json!({"name": name, "bytes": meta.len()}));
        }
        Ok(json!({"runs": runs, "truncated": truncated}))
    }

    /// The metrics file of run `name`, refused unless `name` is one plain folder name and the
    /// file resolves to a path under the runs folder.
    fn metrics_path(&self, name: &str) -> Result<PathBuf, ApiError> {
        let no_run = || {
            ApiError::new(
                Code::NotFound,
                format!(
                    "no run `{}`: a run is a subfolder of the runs folder holding {METRICS_FILE}; see /v1/runs",
                    clip(name, 40)
                ),
            )
        };
        if !is_run_name(name) {
            return Err(ApiError::invalid(format!(
                "run name `{}` is not one folder name of letters, digits, `.`, `_` and `-` (not starting with `.`)",
                clip(name, 40)
            )));
        }
        let path = self
            .root
            .join(name)
            .join(METRICS_FILE)
            .canonicalize()
            .map_err(|_| no_run())?;
        if !path.starts_with(&self.root) || !path.is_file() {
            return Err(no_run());
        }
        Ok(path)
    }

    /// Complete lines (those ending in a newline: a line being written is left for the next
    /// request) of run `name`'s metrics from line `from`, at most `max_lines` of them and
    /// `max_bytes` of text.
    pub fn metrics(
        &self,
        name: &str,
        from: usize,
        max_lines: usize,
        max_bytes: usize,
    ) -> Result<MetricsPage, ApiError> {
        let path = self.metrics_path(name)?;
        let file = File::open(&path).map_err(|e| {
            ApiError::new(Code::Internal, format!("opening the run's metrics: {e}"))
        })?;
        let read_error =
            |e: std::io::Error| ApiError::new(Code::Internal, format!("reading the metrics: {e}"));
        let mut reader = BufReader::new(file);
        let mut skipped = 0;
        while skipped < from {
            // Only complete lines count: a line still being written is not yet a line.
            let mut partial = false;
            let n = skip_line(&mut reader, &mut partial).map_err(read_error)?;
            if n == 0 || partial {
                break;
            }
            skipped += 1;
        }
        let mut page = MetricsPage {
            from,
            lines: Vec::new(),
            next: from,
            more: false,
        };
        if skipped < from {
            return Ok(page);
        }
        let mut bytes = 0;
        let mut line = Vec::new();
        loop {
            line.clear();
            let n = (&mut reader)
                .take(max_bytes as u64 + 1)
                .read_until(b'\n', &mut line)
                .map_err(read_error)?;
            let complete = line.last() == Some(&b'\n');
            let oversized = n > max_bytes;
            if !complete && !oversized {
                break; // the end of the file, or a line still being written
            }
            // An oversized line travels as `null`.
            let cost = if oversized { 4 } else { n };
            if page.lines.len() == max_lines || (bytes + cost > max_bytes && !page.lines.is_empty())
            {
                page.more = true;
                break;
            }
            if oversized {
                if !complete {
                    // Skip the rest of the line without keeping it.
                    let mut partial = false;
                    skip_line(&mut reader, &mut partial).map_err(read_error)?;
                    if partial {
                        break; // still being written: it is answered once complete
                    }
                }
                page.lines.push(Value::Null);
            } else {
                page.lines
                    .push(serde_json::from_slice(&line).unwrap_or(Value::Null));
            }
            bytes += cost;
            page.next += 1;
        }
        Ok(page)
    }
}

/// Reads past the next newline without keeping the text, so a long line costs no memory;
/// `partial` is set when the file ends before a newline. Answers the bytes read.
fn skip_line(reader: &mut impl BufRead, partial: &mut bool) -> std::io::Result<usize> {
    let mut read = 0;
    loop {
        let buf = reader.fill_buf()?;
        if buf.is_empty() {
            *partial = true;
            return Ok(read);
        }
        match buf.iter().position(|&b| b == b'\n') {
            Some(at) => {
                reader.consume(at + 1);
                return Ok(read + at + 1);
            }
            None => {
                let n = buf.len();
                reader.consume(n);
                read += n;
            }
        }
    }
}

/// Whether `name` can name a run: one path component that is no `.`/`..` and no hidden file.
fn is_run_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_name_is_one_plain_folder_name() {
        for good in ["act-ppo", "run_1", "v0.2", "A"] {
            assert!(is_run_name(good), "{good}");
        }
        let long = "a".repeat(MAX_NAME_LEN + 1);
        for bad in [
            "", ".", "..", ".hidden", "a/b", "a\\b", "/etc", "a b", "ü", &long,
        ] {
            assert!(!is_run_name(bad), "{bad}");
        }
    }

    /// A line over the byte bound is answered as null (numbering kept); one still being
    /// written is not answered at all.
    #[test]
    fn oversized_lines_are_null_and_partial_lines_wait() {
        let dir = std::env::temp_dir().join(format!("hardline-runs-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("r")).unwrap();
        let big = format!("{{\"x\": \"{}\"}}\n", "y".repeat(100));
        let text = format!("{{\"a\": 1}}\n{big}{{\"a\": 3}}\n{{\"a\": 4");
        std::fs::write(dir.join("r").join(METRICS_FILE), text).unwrap();
        let runs = RunsDir::new(&dir).unwrap();
        let page = runs.metrics("r", 0, 10, 50).unwrap();
        assert_eq!(
            page.lines,
            vec![json!({"a": 1}), Value::Null, json!({"a": 3})]
        );
        assert_eq!((page.next, page.more), (3, false));
        // The byte bound splits replies between lines.
        let page = runs.metrics("r", 0, 10, 12).unwrap();
        assert_eq!((page.lines.len(), page.next, page.more), (1, 1, true));
        let page = runs.metrics("r", 2, 10, 50).unwrap();
        assert_eq!((page.lines, page.next), (vec![json!({"a": 3})], 3));
        // An oversized line still being written is not answered.
        std::fs::write(dir.join("r").join(METRICS_FILE), "z".repeat(200)).unwrap();
        let page = runs.metrics("r", 0, 10, 50).unwrap();
        assert_eq!((page.lines.len(), page.next), (0, 0));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
