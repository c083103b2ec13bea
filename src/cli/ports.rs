//! `loadrig ports`: the ports a run can use, the built-in simulated rig
//! first.

use loadrig_link::{PortEntry, list_ports};

#[derive(Debug, clap::Args)]
pub struct PortsArgs {
    /// Print the ports as a JSON array of `{kind, path, description, usb}`
    /// (`kind`: "simulated" or "serial"; the simulated rig's path is
    /// "--sim"; `usb`: `vid:pid[:serial]` in hex for a USB port, else
    /// null).
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PortsArgs) -> anyhow::Result<()> {
    let ports = list_ports();
    let serial = ports.iter().filter(|p| !p.is_simulated()).count();
    if args.json {
        let list: Vec<serde_json::Value> = ports
            .iter()
            .map(|p| match p {
                PortEntry::Simulated => serde_json::json!({
                    "kind": "simulated",
                    "path": "--sim",
                    "description": p.to_string(),
                    "usb": null,
                }),
                PortEntry::Serial {
                    path,
                    description,
                    usb,
                } => serde_json::json!({
                    "kind": "serial",
                    "path": path,
                    "description": description,
                    "usb": usb.as_ref().map(ToString::to_string),
                }),
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&list)?);
        return Ok(());
    }
    for p in &ports {
        match p {
            PortEntry::Simulated => println!(
                "{:<24} {p} — `loadrig run --sim ...` starts it on a pseudo-terminal",
                "--sim"
            ),
            PortEntry::Serial {
                path, description, ..
            } => {
                println!(
                    "{path:<24} {}",
                    if description.is_empty() {
                        "serial port"
                    } else {
                        description
                    }
                )
            }
        }
    }
    if serial == 0 {
        eprintln!(
            "no serial ports found: plug the STM32 in (and check `dmesg`), or use --sim; a port that is not listed can still be opened with `loadrig run --port PATH`"
        );
    }
    Ok(())
}
