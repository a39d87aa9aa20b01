//! `fes-ilc profile list|new|show|edit|delete` (docs/FORMATS.md).

use crate::profile::{ArmSide, Profile, ProfileStore};
use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use std::io::IsTerminal;

#[derive(Debug, Args)]
pub struct ProfileArgs {
    #[command(subcommand)]
    pub command: ProfileCommand,
}

#[derive(Debug, Subcommand)]
pub enum ProfileCommand {
    /// List the profiles in the profiles directory (invalid files are shown with the error).
    List,
    /// Create a profile for a simulated subject (edit `device.stimulator` for hardware).
    New {
        /// Pseudonymous id, e.g. S-017 (letters, digits, '-', '_').
        id: String,
        /// Built-in simulated subject (unimpaired-1, unimpaired-2, stroke-1, stroke-2) or a subject TOML file.
        #[arg(long, default_value = crate::plant::DEFAULT_SUBJECT)]
        subject: String,
        /// The arm to stimulate: left or right.
        #[arg(long, default_value = "left")]
        arm: ArmSide,
    },
    /// Print a profile.
    Show {
        /// Profile id, as `profile list` shows it.
        id: String,
    },
    /// Change values: `--set stimulation.max_pw_us=500 --set arm=right`.
    Edit {
        /// Profile id, as `profile list` shows it.
        id: String,
        /// KEY=VALUE, KEY dotted (e.g. session.trajectory=bell:40, controller.gains.kp_us_per_deg=12).
        #[arg(long = "set", value_name = "KEY=VALUE", required = true)]
        set: Vec<String>,
    },
    /// Delete a profile (and its backup).
    Delete {
        /// Profile id, as `profile list` shows it.
        id: String,
        /// Do not ask.
        #[arg(long)]
        yes: bool,
    },
}

/// Run a `profile` subcommand in the profiles folder (`--profiles DIR`, resolved).
pub fn run(args: &ProfileArgs, profiles: &crate::workflow::Folder) -> anyhow::Result<()> {
    let store = ProfileStore::new(profiles.dir()?);
    let profiles_dir = profiles.flag.as_deref();
    match &args.command {
        ProfileCommand::List => {
            // A directory named on the command line that is not there is a typo more
            // often than an empty directory: said, not listed as empty.
            if profiles_dir.is_some() && !store.dir().exists() {
                anyhow::bail!(
                    "profiles directory {} does not exist (`fes-ilc profile new ID` creates it)",
                    store.dir().display()
                );
            }
            let list = store.list()?;
            if list.is_empty() {
                println!("no profiles in {}", store.dir().display());
                return Ok(());
            }
            println!(
                "{:<16} {:<6} {:<24} {:<10} zeroed",
                "id", "arm", "device", "electrodes"
            );
            for l in list {
                match l.profile {
                    Ok(p) => println!(
                        "{:<16} {:<6} {:<24} {:<10} {}",
                        p.id,
                        p.arm.to_string(),
                        p.device.stimulator,
                        p.electrode_checks
                            .last()
                            .map_or("-".to_string(), |c| c.verdict.to_string()),
                        p.zero.as_ref().map_or("-", |z| z.timestamp.as_str())
                    ),
                    Err(e) => println!("{:<16} INVALID: {e}", l.id),
                }
            }
        }
        ProfileCommand::New { id, subject, arm } => {
            let p = Profile::new_sim(id, subject, *arm)?;
            let path = store.create(&p)?;
            println!("created {}", path.display());
        }
        ProfileCommand::Show { id } => {
            let p = store.load(id)?;
            if let Some(path) = store.find(id)? {
                println!("# {}", path.display());
            }
            print!("{}", p.to_toml());
            // Shown, but a profile naming a missing file is reported (exit 2).
            p.check_files()?;
        }
        ProfileCommand::Edit { id, set } => {
            let file = store.require(id)?;
            // Not while another process works on it (its next save would drop this).
            let _lock = store.lock(&store.load(id)?.id)?;
            let mut p = store.load(id)?;
            let mut sets = Vec::new();
            for kv in set {
                let (k, v) = kv
                    .split_once('=')
                    .with_context(|| format!("--set '{kv}': expected KEY=VALUE"))?;
                sets.push((k.trim(), v.trim()));
            }
            // The same rules as the TUI's edits: a device change moves the limits.
            for c in p.edit(&sets, crate::plant::BUILTIN_SUBJECTS[0])? {
                println!("device change: {c}");
            }
            // Nothing is saved that could not run (a `csv:` trajectory that is missing).
            p.check_files()?;
            // A new id is written into the same file (its name is kept): records made
            // under the old id keep it.
            let path = if p.id != *id {
                let new_id = std::mem::replace(&mut p.id, id.clone());
                let path = store.change_id(&mut p, &file, &new_id)?;
                println!(
                    "profile '{id}' is now '{new_id}' (file name kept; records made as '{id}' keep that id)"
                );
                path
            } else {
                store.save(&p)?
            };
            println!(
                "saved {} (previous version: {}.bak)",
                path.display(),
                path.display()
            );
        }
        ProfileCommand::Delete { id, yes } => {
            let path = store
                .find(id)?
                .ok_or_else(|| crate::profile::ProfileError::NotFound {
                    id: id.clone(),
                    dir: store.dir().display().to_string(),
                })?;
            let _lock = store.lock(id)?;
            if !yes {
                if !std::io::stdin().is_terminal() {
                    bail!("refusing to delete {} without --yes", path.display());
                }
                eprint!("delete profile {id} ({})? [y/N] ", path.display());
                let mut answer = String::new();
                std::io::stdin().read_line(&mut answer)?;
                if !matches!(answer.trim(), "y" | "Y" | "yes") {
                    bail!("not deleted");
                }
            }
            store.delete(id)?;
            println!("deleted {}", path.display());
        }
    }
    Ok(())
}
