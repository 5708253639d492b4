//! `pi0 config --preset NAME`: print a model preset as TOML, the format of `configs/`.

/// Arguments of `pi0 config`.
#[derive(clap::Args)]
pub struct Args {
    /// `pi0` (the public model) or `tiny`.
    #[arg(long, default_value = "pi0")]
    preset: String,
}

/// Prints the preset.
pub fn run(args: Args) -> anyhow::Result<i32> {
    print!(
        "{}",
        pi0_model::Pi0Config::preset(&args.preset)?.to_toml_string()
    );
    Ok(0)
}
