//! Success tables: per task and per suite, as Markdown and JSON.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::error::SimError;
use crate::rollout::EpisodeResult;

/// One row of the table: a task's (or a suite's) episodes.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Row {
    /// Suite.
    pub suite: String,
    /// Task index (`None` for a suite total).
    pub task: Option<usize>,
    /// Task name (empty for a suite total).
    pub name: String,
    /// Episodes.
    pub episodes: usize,
    /// Successful episodes.
    pub successes: usize,
    /// Episodes cut short by an error.
    pub errors: usize,
    /// successes / episodes.
    pub success_rate: f64,
    /// Mean policy steps of the successful episodes.
    pub mean_success_steps: Option<f64>,
    /// Summed episode wall time.
    pub wall_s: f64,
}

fn row(suite: &str, task: Option<usize>, name: &str, eps: &[&EpisodeResult]) -> Row {
    let successes = eps.iter().filter(|e| e.success).count();
    let ok_steps: Vec<f64> = eps
        .iter()
        .filter(|e| e.success)
        .map(|e| e.steps as f64)
        .collect();
    Row {
        suite: suite.into(),
        task,
        name: name.into(),
        episodes: eps.len(),
        successes,
        errors: eps.iter().filter(|e| e.error.is_some()).count(),
        success_rate: if eps.is_empty() {
            0.0
        } else {
            successes as f64 / eps.len() as f64
        },
        mean_success_steps: (!ok_steps.is_empty())
            .then(|| ok_steps.iter().sum::<f64>() / ok_steps.len() as f64),
        wall_s: eps.iter().map(|e| e.wall_s).sum(),
    }
}

/// Task rows, then one total row per suite.
pub fn table(results: &[EpisodeResult]) -> Vec<Row> {
    let mut by_task: BTreeMap<(String, usize), Vec<&EpisodeResult>> = BTreeMap::new();
    for r in results {
        by_task
            .entry((r.suite.clone(), r.task))
            .or_default()
            .push(r);
    }
    let mut rows = Vec::new();
    let mut by_suite: BTreeMap<String, Vec<&EpisodeResult>> = BTreeMap::new();
    for ((suite, task), eps) in &by_task {
        rows.push(row(suite, Some(*task), &eps[0].task_name, eps));
        by_suite
            .entry(suite.clone())
            .or_default()
            .extend(eps.iter().copied());
    }
    for (suite, eps) in &by_suite {
        rows.push(row(suite, None, "", eps));
    }
    rows
}

/// The table as Markdown.
pub fn markdown(rows: &[Row], title: &str) -> String {
    let mut s = format!(
        "# {title}\n\n| suite | task | name | success | episodes | errors | mean steps (successes) |\n|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        let task = r
            .task
            .map(|t| t.to_string())
            .unwrap_or_else(|| "**all**".into());
        let rate = format!(
            "{:.1} % ({}/{})",
            100.0 * r.success_rate,
            r.successes,
            r.episodes
        );
        let rate = if r.task.is_none() {
            format!("**{rate}**")
        } else {
            rate
        };
        let steps = r
            .mean_success_steps
            .map(|s| format!("{s:.0}"))
            .unwrap_or_else(|| "–".into());
        s += &format!(
            "| {} | {task} | {} | {rate} | {} | {} | {steps} |\n",
            r.suite, r.name, r.episodes, r.errors
        );
    }
    s
}

/// Writes results.json and results.md into `dir` (atomically).
pub fn write(
    dir: &Path,
    results: &[EpisodeResult],
    title: &str,
    extra: serde_json::Value,
) -> Result<Vec<Row>, SimError> {
    let rows = table(results);
    let json = serde_json::json!({ "rows": rows, "run": extra });
    write_atomic(
        &dir.join("results.json"),
        serde_json::to_string_pretty(&json).unwrap().as_bytes(),
    )?;
    write_atomic(&dir.join("results.md"), markdown(&rows, title).as_bytes())?;
    Ok(rows)
}

/// temp file + rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| SimError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| SimError::io(path, e))
}
