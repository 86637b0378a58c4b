//! `panoptes record SERVICE... OUT`: what to record (named services or `--all`), and which
//! writer takes it by the output's extension: `.mcap` ([`mcap`]: any streams, several at once,
//! as ROS 2 messages), the event file formats ([`crate::events::record`]: one events service).

pub mod aedat4;
pub mod mcap;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use panoptes_client::{ipc, list_services, resolve_service_name};
use panoptes_proto::Stream;

type Node = panoptes_client::iceoryx2::prelude::Node<ipc::Service>;

/// The positional arguments of `record`: the services, then the output (always last).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Targets {
    /// The services as given (short `node/stream` or full names); empty with `--all`.
    pub services: Vec<String>,
    /// The output file.
    pub out: PathBuf,
}

impl Targets {
    /// Splits `SERVICE... OUT` (the output is the last argument).
    ///
    /// # Errors
    /// No output, no service without `--all`, or services with `--all`.
    pub fn parse(args: &[String], all: bool) -> anyhow::Result<Targets> {
        let Some((out, services)) = args.split_last() else {
            bail!("record: give the output file as the last argument");
        };
        if all && !services.is_empty() {
            bail!("record: --all records every data service; name no service with it");
        }
        if !all && services.is_empty() {
            bail!("record: name at least one service before the output (or use --all)");
        }
        Ok(Targets {
            services: services.to_vec(),
            out: PathBuf::from(out),
        })
    }
}

/// Whether `path` is an MCAP output.
#[must_use]
pub fn is_mcap(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// One service to record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Target {
    /// `panoptes/<node>/<stream>`.
    pub service: String,
    /// The source or plugin.
    pub node: String,
    /// The stream.
    pub stream: Stream,
}

/// The full names of the services to record, each once, in the order given; with `--all`
/// every data service of the domain (waiting up to `timeout` for the first to appear).
///
/// # Errors
/// A malformed service name, or no service at all with `--all`.
pub fn resolve(node: &Node, targets: &Targets, timeout: Duration) -> anyhow::Result<Vec<Target>> {
    let mut out: Vec<Target> = Vec::new();
    if targets.services.is_empty() {
        let deadline = Instant::now() + timeout;
        loop {
            for s in list_services(node).context("listing the services")? {
                out.push(Target {
                    service: s.service,
                    node: s.node,
                    stream: s.stream,
                });
            }
            if !out.is_empty() || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if out.is_empty() {
            bail!(
                "record --all: no panoptes service in this domain within {} s (is panoptesd running?)",
                timeout.as_secs_f64()
            );
        }
        return Ok(out);
    }
    for name in &targets.services {
        let (service, stream) = resolve_service_name(name)?;
        let node_name = panoptes_proto::parse_service_name(&service)
            .map(|(n, _)| n.to_owned())
            .unwrap_or_default();
        if !out.iter().any(|t| t.service == service) {
            out.push(Target {
                service,
                node: node_name,
                stream,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn the_output_is_the_last_argument() {
        let t = Targets::parse(&args(&["pano/frames", "dvs/events", "out.mcap"]), false)
            .expect("parses");
        assert_eq!(t.services, args(&["pano/frames", "dvs/events"]));
        assert_eq!(t.out, PathBuf::from("out.mcap"));
        assert!(is_mcap(&t.out) && !is_mcap(Path::new("x.aedat4")));
        let all = Targets::parse(&args(&["all.MCAP"]), true).expect("parses");
        assert!(all.services.is_empty() && is_mcap(&all.out));
        assert!(Targets::parse(&args(&["out.mcap"]), false).is_err());
        assert!(Targets::parse(&args(&["dvs/events", "out.mcap"]), true).is_err());
        assert!(Targets::parse(&[], true).is_err());
    }

    #[test]
    fn clap_takes_services_then_output_with_options_anywhere() {
        use clap::Parser;
        let cli = crate::Cli::try_parse_from([
            "panoptes",
            "record",
            "--compression",
            "lz4",
            "pano/frames",
            "dvs/events",
            "out.mcap",
            "--duration-s",
            "2",
        ])
        .expect("parses");
        let crate::Command::Record {
            args, compression, ..
        } = cli.command
        else {
            panic!("record");
        };
        assert_eq!(args, self::args(&["pano/frames", "dvs/events", "out.mcap"]));
        assert_eq!(compression, mcap::McapCompression::Lz4);
    }
}
