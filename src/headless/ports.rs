//! `fes-ilc ports`: list serial ports.

/// Arguments of `fes-ilc ports`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct PortsArgs {
    /// One JSON object per port, then a summary line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PortsArgs) -> anyhow::Result<()> {
    let ports = crate::device::ports::list()
        .map_err(|e| anyhow::anyhow!("cannot list serial ports: {e}"))?;
    if args.json {
        for p in &ports {
            let mut v = serde_json::to_value(p)?;
            v["devices"] = serde_json::json!(crate::device::ports::device_specs(&p.name));
            println!("{v}");
        }
        println!("{}", serde_json::json!({ "ports": ports.len() }));
        return Ok(());
    }
    if ports.is_empty() {
        println!("no serial ports found (for a test device run `fes-ilc emulate`)");
        return Ok(());
    }
    let w = ports.iter().map(|p| p.name.len()).max().unwrap_or(4).max(4);
    println!("{:<w$}  type", "port");
    for p in &ports {
        match &p.detail {
            Some(d) => println!("{:<w$}  {} ({d})", p.name, p.kind),
            None => println!("{:<w$}  {}", p.name, p.kind),
        }
    }
    println!(
        "use a port as --device serial:PORT (fes-ilc FSP/1 board), rehastim2:PORT (RehaStim2, ScienceMode 2) or rehamove:PORT (RehaMove3/P24, ScienceMode 4)"
    );
    Ok(())
}
