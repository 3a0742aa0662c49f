//! `quadctl credentials`: creates a split run's TLS credentials now (what `quadctl run --role
//! plant` with tls/ endpoints does on first use), e.g. to copy the controller's part to a Pi
//! before the first run.

use anyhow::{bail, Result};
use clap::Args;
use quadctl::realtime::credentials;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CredentialsArgs {
    /// Where to create them [default: ~/.config/quadctl/hil]; refused if credentials exist there.
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

pub fn run(a: CredentialsArgs) -> Result<()> {
    let Some(dir) = a.dir.or_else(credentials::default_dir) else {
        bail!("no HOME or XDG_CONFIG_HOME: give --dir");
    };
    credentials::create(&dir)?;
    println!(
        "created {}: copy ca.pem, controller.pem and controller.key to the controller host (docs/hil.md); ca.key stays here",
        dir.display()
    );
    Ok(())
}
