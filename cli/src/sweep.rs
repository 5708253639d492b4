//! `pi0 steer sweep`: the single-layer TLI ablation — one evaluation per layer with the
//! interpolation applied at that layer only, plus all layers together — and a success-per-layer
//! table (Markdown, JSON) and plot (PNG).

use std::path::PathBuf;

use anyhow::bail;
use pi0_steer::Intervention;
use pi0_steer::schedule::Alpha;
use serde_json::json;

use crate::eval::{Args as EvalArgs, Steering, evaluate};

/// Arguments of `pi0 steer sweep`.
#[derive(clap::Args)]
pub struct Args {
    /// Base task A's text latent (`pi0 steer collect`).
    #[arg(long)]
    a: PathBuf,
    /// Base task B's text latent.
    #[arg(long)]
    b: PathBuf,
    /// Layers to try one at a time, e.g. `1-17` or `1,5,9` (default every VLM layer but 0).
    #[arg(long)]
    layers: Option<String>,
    /// α per inference call: `linspace(0, 1, N + 2)[k]`.
    #[arg(long, default_value_t = 24)]
    alpha_n: usize,
    /// Blank the prompt as well.
    #[arg(long)]
    blank: bool,
    /// Also interpolate the text embeddings (TLI⁺).
    #[arg(long)]
    tei: bool,
    /// The evaluation (suite, tasks, checkpoint, trials, prompt, out, …).
    #[command(flatten)]
    eval: EvalArgs,
}

fn parse_layers(spec: &str) -> anyhow::Result<Vec<usize>> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((lo, hi)) => {
                let (lo, hi): (usize, usize) = (lo.trim().parse()?, hi.trim().parse()?);
                if lo > hi {
                    bail!("--layers {part}: empty range");
                }
                out.extend(lo..=hi);
            }
            None => out.push(part.parse()?),
        }
    }
    Ok(out)
}

/// Runs the sweep.
pub fn run(a: Args) -> anyhow::Result<i32> {
    if a.eval.policy != "pi0" {
        bail!("steer sweep needs --policy pi0 and --checkpoint");
    }
    if a.eval.steer.is_some() {
        bail!("steer sweep builds its own interventions: drop --steer");
    }
    let Some(ckpt) = &a.eval.checkpoint else {
        bail!("steer sweep needs --checkpoint");
    };
    let depth = pi0_model::checkpoint::load_checkpoint_config(ckpt)?
        .0
        .vlm
        .depth;
    let layers = match &a.layers {
        Some(s) => parse_layers(s)?,
        None => (1..depth).collect(),
    };
    if let Some(l) = layers.iter().find(|l| **l >= depth) {
        bail!("--layers: layer {l} out of range (the VLM has {depth} layers)");
    }
    let tli = |layers: Option<Vec<usize>>| Intervention::Tli {
        a: a.a.display().to_string(),
        b: a.b.display().to_string(),
        alpha: Alpha::PerCall { n: a.alpha_n },
        layers,
        blank: a.blank,
        tei: a.tei,
        slots: Default::default(),
    };
    let root = a.eval.out.clone();
    let mut rows = Vec::new();
    let mut series = Vec::new();
    let mut runs: Vec<(String, Option<Intervention>)> =
        vec![("none".into(), None), ("all".into(), Some(tli(None)))];
    runs.extend(
        layers
            .iter()
            .map(|l| (format!("{l}"), Some(tli(Some(vec![*l]))))),
    );
    for (name, intervention) in runs {
        let out = root.join(format!("layer_{name}"));
        let steering = intervention.map_or(Steering::None, Steering::All);
        let (table, _) = evaluate(&a.eval, steering, &out)?;
        let total = table.last().expect("a suite row").clone();
        tracing::info!("layer {name}: {:.1} %", 100.0 * total.success_rate);
        if let Ok(l) = name.parse::<f64>() {
            series.push((l, total.success_rate));
        }
        rows.push(json!({"layer": name, "success_rate": total.success_rate,
                         "successes": total.successes, "episodes": total.episodes}));
    }
    let mut md = String::from("# TLI single-layer sweep\n\n| layer | success |\n|---|---|\n");
    for r in &rows {
        md += &format!(
            "| {} | {:.1} % ({}/{}) |\n",
            r["layer"].as_str().unwrap(),
            100.0 * r["success_rate"].as_f64().unwrap(),
            r["successes"],
            r["episodes"]
        );
    }
    let write =
        |name: &str, bytes: &[u8]| pi0_model::checkpoint::write_atomic(&root.join(name), bytes);
    write("sweep.md", md.as_bytes())?;
    write(
        "sweep.json",
        serde_json::to_string_pretty(&json!({"rows": rows}))?.as_bytes(),
    )?;
    let rate = |name: &str| {
        rows.iter()
            .find(|r| r["layer"] == name)
            .and_then(|r| r["success_rate"].as_f64())
            .unwrap_or(0.0)
    };
    pi0_train::plot::plot_rates(
        &root.join("sweep.png"),
        "TLI at a single layer",
        "layer",
        &series,
        &[
            ("no steering", rate("none")),
            ("TLI at every layer", rate("all")),
        ],
    )?;
    print!("{md}");
    Ok(0)
}

#[cfg(test)]
mod tests {
    #[test]
    fn layer_lists_and_ranges() {
        assert_eq!(super::parse_layers("1-3,7").unwrap(), vec![1, 2, 3, 7]);
        assert!(super::parse_layers("5-2").is_err());
        assert!(super::parse_layers("x").is_err());
    }
}
