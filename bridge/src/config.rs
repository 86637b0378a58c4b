//! The bridge's configuration file: `[bridge]`, `[zenoh]`, `[[export]]`, `[[import]]`.
//!
//! Errors are [`panoptes_config::ConfigError`]s, `FILE:LINE:COLUMN: key: reason`, as the
//! daemon's: the text is parsed once into toml's spanned tree and every key is read from it
//! with its position. `[zenoh]` is zenoh's own configuration: `mode`, `listen` and `connect`
//! are the short forms of zenoh's `mode`, `listen.endpoints` and `connect.endpoints`; every
//! other key under `[zenoh]` (for example `[zenoh.transport.link.tls]` or
//! `[zenoh.transport.auth.usrpwd]`) is handed to zenoh unchanged, and a key or value zenoh
//! refuses is reported at its position with zenoh's reason.

use std::time::Duration;

use panoptes_config::{ConfigError, ErrorKind};
use panoptes_proto::{Stream, parse_service_name};
use serde_json::Value;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// What `[[export]]` sends: one local service to one key expression.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportConfig {
    /// The local iceoryx2 service, `panoptes/<node>/<stream>`.
    pub service: String,
    /// Its stream.
    pub stream: Stream,
    /// The zenoh key expression: `[<prefix>/]panoptes/<node>/<stream>`.
    pub key: String,
    /// `ros2`: also publish as a ROS 2 topic (needs the ROS 2 encoders; refused for now).
    pub ros2: bool,
    /// `max_hz`: at most this many samples per second go out (the rest are skipped, counted).
    pub max_hz: Option<f64>,
    /// `downscale`: frames box-filtered by this factor before sending (2..=64).
    pub downscale: Option<u32>,
    /// `queue`: samples waiting for the link before the bridge drops (1..=1024; default 4 for
    /// frames, 256 for the other streams, as the daemon's subscriber buffers).
    pub queue: usize,
    /// `wait_remote`: subscribe to the local service only once a remote subscriber matches
    /// the key (default true): a bridge nobody listens to takes nothing from the daemon.
    pub wait_remote: bool,
}

/// What `[[import]]` receives: one key expression republished as a local service.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportConfig {
    /// The local iceoryx2 service created, `panoptes/<node>/<stream>`.
    pub service: String,
    /// Its stream.
    pub stream: Stream,
    /// The zenoh key expression subscribed to: `[<prefix>/]panoptes/<node>/<stream>`.
    pub key: String,
}

/// A valid bridge configuration.
#[derive(Debug)]
pub struct BridgeConfig {
    /// The file name as given.
    pub origin: String,
    /// zenoh's configuration, built from `[zenoh]`.
    pub zenoh: zenoh::Config,
    /// `[zenoh] mode`.
    pub mode: String,
    /// `[zenoh] listen`.
    pub listen: Vec<String>,
    /// `[zenoh] connect`.
    pub connect: Vec<String>,
    /// `[bridge] stats_interval_s`: how often the counters are logged (and printed with
    /// `--json`).
    pub stats_interval: Duration,
    /// The exports, in file order.
    pub exports: Vec<ExportConfig>,
    /// The imports, in file order.
    pub imports: Vec<ImportConfig>,
    /// Deliberate but risky settings, to be logged as warnings (a listen address other than
    /// loopback).
    pub warnings: Vec<String>,
}

/// The listen address when `[zenoh] listen` is absent: loopback only, so that nothing is
/// reachable from another host unless the file says so.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

const TOP_KEYS: &[&str] = &["bridge", "zenoh", "export", "import"];
const BRIDGE_KEYS: &[&str] = &["stats_interval_s"];
const EXPORT_KEYS: &[&str] = &[
    "service",
    "prefix",
    "ros2",
    "max_hz",
    "downscale",
    "queue",
    "wait_remote",
];
const IMPORT_KEYS: &[&str] = &["service", "prefix"];
const MODES: &[&str] = &["peer", "client", "router"];

/// Reads and validates the file at `path`.
///
/// # Errors
/// The first problem, in file order; an unreadable file is an error at `1:1` with key path
/// `<file>`.
pub fn from_file(path: &std::path::Path) -> Result<BridgeConfig, ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        kind: ErrorKind::Read,
        file: origin.clone(),
        line: 1,
        column: 1,
        key_path: "<file>".to_owned(),
        reason: format!("cannot read the file: {e}"),
    })?;
    from_str(&text, &origin)
}

/// Parses and validates `text`; `origin` names it in errors.
///
/// # Errors
/// The first problem, in file order.
pub fn from_str(text: &str, origin: &str) -> Result<BridgeConfig, ConfigError> {
    let root = DeTable::parse(text).map_err(|e| {
        let offset = e.span().map_or(0, |s| s.start);
        ConfigError::at(
            ErrorKind::Syntax,
            origin,
            text,
            offset,
            "<toml>",
            e.message().trim().to_owned(),
        )
    })?;
    let p = Ctx { text, origin };
    let root = root.get_ref();
    p.known_keys(root, "", TOP_KEYS)?;

    let mut stats_interval = Duration::from_secs(1);
    if let Some(bridge) = root.get("bridge") {
        let table = p.table(bridge, "bridge")?;
        p.known_keys(table, "bridge", BRIDGE_KEYS)?;
        if let Some(v) = table.get("stats_interval_s") {
            let s = p.number(v, "bridge.stats_interval_s")?;
            if !(0.05..=3600.0).contains(&s) {
                return Err(p.invalid(v, "bridge.stats_interval_s", "must be 0.05..=3600"));
            }
            stats_interval = Duration::from_secs_f64(s);
        }
    }

    let (zenoh, mode, listen, connect, warnings) = match root.get("zenoh") {
        Some(z) => p.zenoh(p.table(z, "zenoh")?)?,
        None => p.zenoh(&DeTable::default())?,
    };

    let mut exports = Vec::new();
    for (i, t) in p.tables(root, "export")?.into_iter().enumerate() {
        exports.push(p.export(t, &format!("export[{i}]"))?);
    }
    let mut imports: Vec<ImportConfig> = Vec::new();
    for (i, t) in p.tables(root, "import")?.into_iter().enumerate() {
        let path = format!("import[{i}]");
        let import = p.import(t, &path)?;
        if let Some(v) = t.get("service") {
            if imports.iter().any(|o| o.service == import.service) {
                return Err(p.invalid(
                    v,
                    &format!("{path}.service"),
                    &format!("{} is imported twice", import.service),
                ));
            }
            if exports.iter().any(|e| e.service == import.service) {
                return Err(p.invalid(
                    v,
                    &format!("{path}.service"),
                    &format!(
                        "{} is also exported: a bridge cannot both export a service and \
                         publish it",
                        import.service
                    ),
                ));
            }
        }
        imports.push(import);
    }
    for (i, t) in p.tables(root, "export")?.into_iter().enumerate() {
        let key = &exports[i].key;
        if exports[..i].iter().any(|e| &e.key == key)
            && let Some(v) = t.get("service")
        {
            return Err(p.invalid(
                v,
                &format!("export[{i}].service"),
                &format!("key expression {key} is exported twice"),
            ));
        }
    }
    Ok(BridgeConfig {
        origin: origin.to_owned(),
        zenoh,
        mode,
        listen,
        connect,
        stats_interval,
        exports,
        imports,
        warnings,
    })
}

/// Whether a zenoh endpoint (`tcp/127.0.0.1:7447`, `tls/[::1]:7447#...`) names a loopback
/// address only.
#[must_use]
pub fn is_loopback_endpoint(endpoint: &str) -> bool {
    let Some((_, rest)) = endpoint.split_once('/') else {
        return false;
    };
    let address = rest.split(['#', '?']).next().unwrap_or("");
    let host = match address.strip_prefix('[') {
        Some(v6) => v6.split(']').next().unwrap_or(""),
        None => address.rsplit_once(':').map_or(address, |(h, _)| h),
    };
    match host.parse::<std::net::IpAddr>() {
        Ok(ip) => ip.is_loopback(),
        Err(_) => host == "localhost",
    }
}

/// The zenoh key expression of a service: `[<prefix>/]panoptes/<node>/<stream>`.
#[must_use]
pub fn key_of(prefix: Option<&str>, service: &str) -> String {
    match prefix {
        Some(p) if !p.is_empty() => format!("{}/{service}", p.trim_end_matches('/')),
        _ => service.to_owned(),
    }
}

struct Ctx<'t> {
    text: &'t str,
    origin: &'t str,
}

type Zenoh = (zenoh::Config, String, Vec<String>, Vec<String>, Vec<String>);

impl Ctx<'_> {
    fn err<T>(&self, kind: ErrorKind, v: &Spanned<T>, path: &str, reason: &str) -> ConfigError {
        ConfigError::at(kind, self.origin, self.text, v.span().start, path, reason)
    }

    fn invalid<T>(&self, v: &Spanned<T>, path: &str, reason: &str) -> ConfigError {
        self.err(ErrorKind::Invalid, v, path, reason)
    }

    fn schema<T>(&self, v: &Spanned<T>, path: &str, reason: &str) -> ConfigError {
        self.err(ErrorKind::Schema, v, path, reason)
    }

    fn known_keys(
        &self,
        table: &DeTable<'_>,
        path: &str,
        known: &[&str],
    ) -> Result<(), ConfigError> {
        for key in table.keys() {
            if !known.contains(&key.get_ref().as_ref()) {
                let full = join(path, key.get_ref());
                return Err(self.schema(
                    key,
                    &full,
                    &format!("unknown key; expected one of {}", known.join(", ")),
                ));
            }
        }
        Ok(())
    }

    fn table<'a, 'i>(
        &self,
        v: &'a Spanned<DeValue<'i>>,
        path: &str,
    ) -> Result<&'a DeTable<'i>, ConfigError> {
        v.get_ref().as_table().ok_or_else(|| {
            self.schema(
                v,
                path,
                &format!("expected a table, found {}", v.get_ref().type_str()),
            )
        })
    }

    /// `[[name]]`: the array of tables (empty when absent).
    fn tables<'a, 'i>(
        &self,
        root: &'a DeTable<'i>,
        name: &str,
    ) -> Result<Vec<&'a DeTable<'i>>, ConfigError> {
        let Some(v) = root.get(name) else {
            return Ok(Vec::new());
        };
        let Some(array) = v.get_ref().as_array() else {
            return Err(self.schema(v, name, &format!("expected [[{name}]] tables")));
        };
        array
            .iter()
            .enumerate()
            .map(|(i, t)| self.table(t, &format!("{name}[{i}]")))
            .collect()
    }

    fn string(&self, v: &Spanned<DeValue<'_>>, path: &str) -> Result<String, ConfigError> {
        v.get_ref().as_str().map(str::to_owned).ok_or_else(|| {
            self.schema(
                v,
                path,
                &format!("expected a string, found {}", v.get_ref().type_str()),
            )
        })
    }

    fn boolean(&self, v: &Spanned<DeValue<'_>>, path: &str) -> Result<bool, ConfigError> {
        v.get_ref().as_bool().ok_or_else(|| {
            self.schema(
                v,
                path,
                &format!("expected true or false, found {}", v.get_ref().type_str()),
            )
        })
    }

    fn integer(&self, v: &Spanned<DeValue<'_>>, path: &str) -> Result<i64, ConfigError> {
        v.get_ref()
            .as_integer()
            .and_then(|i| i64::from_str_radix(&i.as_str().replace('_', ""), i.radix()).ok())
            .ok_or_else(|| {
                self.schema(
                    v,
                    path,
                    &format!("expected an integer, found {}", v.get_ref().type_str()),
                )
            })
    }

    fn number(&self, v: &Spanned<DeValue<'_>>, path: &str) -> Result<f64, ConfigError> {
        if let Some(f) = v.get_ref().as_float() {
            return f
                .as_str()
                .replace('_', "")
                .parse::<f64>()
                .map_err(|_| self.schema(v, path, "expected a number"));
        }
        self.integer(v, path).map(|i| i as f64).map_err(|_| {
            self.schema(
                v,
                path,
                &format!("expected a number, found {}", v.get_ref().type_str()),
            )
        })
    }

    fn strings(&self, v: &Spanned<DeValue<'_>>, path: &str) -> Result<Vec<String>, ConfigError> {
        let Some(array) = v.get_ref().as_array() else {
            return Err(self.schema(
                v,
                path,
                &format!(
                    "expected an array of strings, found {}",
                    v.get_ref().type_str()
                ),
            ));
        };
        array
            .iter()
            .enumerate()
            .map(|(i, s)| self.string(s, &format!("{path}[{i}]")))
            .collect()
    }

    /// `service` (required, `panoptes/<node>/<stream>`) and `prefix` of an export or import.
    fn service_and_key(
        &self,
        t: &DeTable<'_>,
        path: &str,
        anchor: &Spanned<DeValue<'_>>,
    ) -> Result<(String, Stream, String), ConfigError> {
        let Some(v) = t.get("service") else {
            return Err(self.schema(anchor, path, "missing key `service`"));
        };
        let spath = format!("{path}.service");
        let service = self.string(v, &spath)?;
        let Some((_, stream)) = parse_service_name(&service) else {
            return Err(self.invalid(
                v,
                &spath,
                &format!(
                    "{service:?} is not a panoptes data service: expected panoptes/<node>/<stream> \
                     with stream frames, events, raw, imu or triggers"
                ),
            ));
        };
        let prefix = match t.get("prefix") {
            Some(v) => {
                let ppath = format!("{path}.prefix");
                let prefix = self.string(v, &ppath)?;
                let ok = !prefix.is_empty()
                    && prefix.split('/').all(|chunk| {
                        !chunk.is_empty()
                            && !chunk.starts_with('@')
                            && !chunk.contains(['*', '$', '?', '#', ' '])
                    });
                if !ok {
                    return Err(self.invalid(
                        v,
                        &ppath,
                        "must be one or more non-empty key chunks separated by `/`, without \
                         `*`, `$`, `?`, `#`, spaces or a leading `@` (for example a host name)",
                    ));
                }
                Some(prefix)
            }
            None => None,
        };
        let key = key_of(prefix.as_deref(), &service);
        Ok((service, stream, key))
    }

    fn export(&self, t: &DeTable<'_>, path: &str) -> Result<ExportConfig, ConfigError> {
        self.known_keys(t, path, EXPORT_KEYS)?;
        let anchor = first_value(t);
        let (service, stream, key) = match &anchor {
            Some(a) => self.service_and_key(t, path, a)?,
            None => return Err(self.empty_table(path)),
        };
        let mut export = ExportConfig {
            service,
            stream,
            key,
            ros2: false,
            max_hz: None,
            downscale: None,
            queue: if stream == Stream::Frames { 4 } else { 256 },
            wait_remote: true,
        };
        if let Some(v) = t.get("ros2") {
            export.ros2 = self.boolean(v, &format!("{path}.ros2"))?;
            if export.ros2 {
                return Err(self.invalid(
                    v,
                    &format!("{path}.ros2"),
                    "ROS 2 topics are not available in this build of panoptes-bridge (the \
                     rmw_zenoh encoders are not in yet); remove the key or set it to false",
                ));
            }
        }
        if let Some(v) = t.get("max_hz") {
            let hz = self.number(v, &format!("{path}.max_hz"))?;
            if !(hz.is_finite() && hz > 0.0 && hz <= 100_000.0) {
                return Err(self.invalid(
                    v,
                    &format!("{path}.max_hz"),
                    "must be > 0 and <= 100000",
                ));
            }
            export.max_hz = Some(hz);
        }
        if let Some(v) = t.get("downscale") {
            let dpath = format!("{path}.downscale");
            let n = self.integer(v, &dpath)?;
            if export.stream != Stream::Frames {
                return Err(self.invalid(
                    v,
                    &dpath,
                    &format!(
                        "only frames can be downscaled; {} carries {}",
                        export.service, export.stream
                    ),
                ));
            }
            if !(1..=64).contains(&n) {
                return Err(self.invalid(v, &dpath, "must be 1..=64"));
            }
            export.downscale = (n > 1).then_some(n as u32);
        }
        if let Some(v) = t.get("queue") {
            let qpath = format!("{path}.queue");
            let n = self.integer(v, &qpath)?;
            if !(1..=1024).contains(&n) {
                return Err(self.invalid(v, &qpath, "must be 1..=1024"));
            }
            export.queue = n as usize;
        }
        if let Some(v) = t.get("wait_remote") {
            export.wait_remote = self.boolean(v, &format!("{path}.wait_remote"))?;
        }
        Ok(export)
    }

    fn import(&self, t: &DeTable<'_>, path: &str) -> Result<ImportConfig, ConfigError> {
        self.known_keys(t, path, IMPORT_KEYS)?;
        let Some(anchor) = first_value(t) else {
            return Err(self.empty_table(path));
        };
        let (service, stream, key) = self.service_and_key(t, path, &anchor)?;
        Ok(ImportConfig {
            service,
            stream,
            key,
        })
    }

    fn empty_table(&self, path: &str) -> ConfigError {
        // An empty `[[export]]` has no value to point at: point at its header.
        let header = if path.starts_with("export") {
            "[[export]]"
        } else {
            "[[import]]"
        };
        let offset = self.text.find(header).unwrap_or(0);
        ConfigError::at(
            ErrorKind::Schema,
            self.origin,
            self.text,
            offset,
            path,
            "missing key `service`",
        )
    }

    fn zenoh(&self, t: &DeTable<'_>) -> Result<Zenoh, ConfigError> {
        let mut config = zenoh::Config::default();
        let mut warnings = Vec::new();
        let mode = match t.get("mode") {
            Some(v) => {
                let m = self.string(v, "zenoh.mode")?;
                if !MODES.contains(&m.as_str()) {
                    return Err(self.schema(
                        v,
                        "zenoh.mode",
                        &format!("unknown mode {m:?}; expected one of {}", MODES.join(", ")),
                    ));
                }
                m
            }
            None => "peer".to_owned(),
        };
        let listen = match t.get("listen") {
            Some(v) => {
                let l = self.strings(v, "zenoh.listen")?;
                for (i, e) in l.iter().enumerate() {
                    if !is_loopback_endpoint(e) {
                        warnings.push(format!(
                            "{}: zenoh.listen[{i}]: {e} accepts connections from other hosts; \
                             every exported stream is readable by whoever connects unless \
                             TLS client authentication or user-password authentication is \
                             configured under [zenoh.transport]",
                            self.origin
                        ));
                    }
                }
                l
            }
            None => vec![DEFAULT_LISTEN.to_owned()],
        };
        let connect = match t.get("connect") {
            Some(v) => self.strings(v, "zenoh.connect")?,
            None => Vec::new(),
        };
        let json = |v: Value| v.to_string();
        let fixed: [(&str, String, Option<&Spanned<DeValue<'_>>>); 4] = [
            ("mode", json(Value::from(mode.as_str())), t.get("mode")),
            (
                "listen/endpoints",
                json(Value::from(listen.clone())),
                t.get("listen"),
            ),
            (
                "connect/endpoints",
                json(Value::from(connect.clone())),
                t.get("connect"),
            ),
            // No multicast scouting unless the file asks for it: a bridge talks to the
            // endpoints it is given.
            ("scouting/multicast/enabled", "false".to_owned(), None),
        ];
        for (key, value, at) in fixed {
            if let Err(e) = config.insert_json5(key, &value) {
                let offset = at.map_or(0, |s| s.span().start);
                return Err(ConfigError::at(
                    ErrorKind::Invalid,
                    self.origin,
                    self.text,
                    offset,
                    format!("zenoh.{}", key.replace('/', ".")),
                    format!("zenoh refuses it: {e}"),
                ));
            }
        }
        for (key, value) in t.iter() {
            if ["mode", "listen", "connect"].contains(&key.get_ref().as_ref()) {
                continue;
            }
            self.pass_through(&mut config, key.get_ref(), value)?;
        }
        Ok((config, mode, listen, connect, warnings))
    }

    /// Hands `[zenoh.<path>]` to zenoh leaf by leaf, so zenoh's defaults of the keys the file
    /// does not set are kept.
    fn pass_through(
        &self,
        config: &mut zenoh::Config,
        path: &str,
        value: &Spanned<DeValue<'_>>,
    ) -> Result<(), ConfigError> {
        if let Some(table) = value.get_ref().as_table()
            && !table.is_empty()
        {
            for (k, v) in table.iter() {
                self.pass_through(config, &format!("{path}/{}", k.get_ref()), v)?;
            }
            return Ok(());
        }
        let json = to_json(value.get_ref());
        config.insert_json5(path, &json.to_string()).map_err(|e| {
            self.invalid(
                value,
                &format!("zenoh.{}", path.replace('/', ".")),
                &format!("zenoh refuses it: {}", one_line(&e.to_string())),
            )
        })
    }
}

fn first_value<'a, 'i>(t: &'a DeTable<'i>) -> Option<Spanned<DeValue<'i>>> {
    t.values().next().cloned()
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_owned()
    } else {
        format!("{path}.{key}")
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A TOML value as JSON (for zenoh's `insert_json5`).
fn to_json(v: &DeValue<'_>) -> Value {
    match v {
        DeValue::String(s) => Value::from(s.as_ref()),
        DeValue::Integer(i) => i64::from_str_radix(&i.as_str().replace('_', ""), i.radix())
            .map_or(Value::Null, Value::from),
        DeValue::Float(f) => f
            .as_str()
            .replace('_', "")
            .parse::<f64>()
            .ok()
            .and_then(serde_json::Number::from_f64)
            .map_or(Value::Null, Value::Number),
        DeValue::Boolean(b) => Value::from(*b),
        DeValue::Datetime(d) => Value::from(d.to_string()),
        DeValue::Array(a) => Value::Array(a.iter().map(|x| to_json(x.get_ref())).collect()),
        DeValue::Table(t) => Value::Object(
            t.iter()
                .map(|(k, v)| (k.get_ref().to_string(), to_json(v.get_ref())))
                .collect(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        match from_str(text, "b.toml") {
            Ok(_) => panic!("accepted: {text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_full_file_parses() {
        let c = from_str(
            "[zenoh]\nmode = \"peer\"\nlisten = [\"tcp/127.0.0.1:7447\"]\nconnect = [\"tcp/10.0.0.2:7447\"]\n\
             [[export]]\nservice = \"panoptes/pano/frames\"\nmax_hz = 10\ndownscale = 4\nprefix = \"robot1\"\n\
             [[import]]\nservice = \"panoptes/dvs/events\"\n",
            "b.toml",
        )
        .expect("valid");
        assert_eq!(c.exports[0].key, "robot1/panoptes/pano/frames");
        assert_eq!(c.exports[0].downscale, Some(4));
        assert_eq!(c.exports[0].max_hz, Some(10.0));
        assert_eq!(c.imports[0].stream, Stream::Events);
        assert!(c.warnings.is_empty());
    }

    #[test]
    fn errors_name_the_position_and_key() {
        assert_eq!(
            err("[[export]]\nservice = \"panoptes/pano/frames\"\nmax_hz = -1\n"),
            "b.toml:3:10: export[0].max_hz: must be > 0 and <= 100000"
        );
        assert_eq!(
            err("[[export]]\nservice = \"panoptes/dvs/events\"\ndownscale = 2\n"),
            "b.toml:3:13: export[0].downscale: only frames can be downscaled; panoptes/dvs/events carries events"
        );
        assert_eq!(
            err("[zenoh]\nmode = \"mesh\"\n"),
            "b.toml:2:8: zenoh.mode: unknown mode \"mesh\"; expected one of peer, client, router"
        );
        assert_eq!(
            err("[[import]]\nservice = \"dvs/events\"\n"),
            "b.toml:2:11: import[0].service: \"dvs/events\" is not a panoptes data service: expected panoptes/<node>/<stream> with stream frames, events, raw, imu or triggers"
        );
        assert_eq!(
            err("[[export]]\nservise = \"panoptes/a/frames\"\n"),
            "b.toml:2:1: export[0].servise: unknown key; expected one of service, prefix, ros2, max_hz, downscale, queue, wait_remote"
        );
        assert!(
            err("[zenoh.transport.link.tx]\nbatch_size = \"big\"\n")
                .starts_with("b.toml:2:14: zenoh.transport.link.tx.batch_size: zenoh refuses it:")
        );
        assert!(err("[zenoh\n").starts_with("b.toml:1:"));
    }

    #[test]
    fn non_loopback_listen_is_a_warning() {
        let c = from_str(
            "[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\", \"tcp/[::1]:7448\"]\n",
            "b.toml",
        )
        .expect("valid");
        assert_eq!(c.warnings.len(), 1);
        assert!(c.warnings[0].contains("zenoh.listen[0]: tcp/0.0.0.0:7447"));
        assert!(is_loopback_endpoint("tcp/localhost:7447"));
        assert!(is_loopback_endpoint("tls/127.0.0.1:7447#iface=lo"));
        assert!(!is_loopback_endpoint("tcp/192.0.2.1:7447"));
        let c = from_str("", "b.toml").expect("empty is valid");
        assert_eq!(c.listen, vec![DEFAULT_LISTEN.to_owned()]);
    }
}
