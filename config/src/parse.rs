//! From TOML text to [`Config`]: the document walk that keeps every position.
//!
//! The text is parsed once into toml's spanned tree ([`DeTable`]). The walk then reads each
//! `[[source]]` / `[[plugin]]` table's `kind` first, splits the keys every node shares (`name`,
//! `kind`, `enabled`, `input`, `qos`, `sched`, `cpus`) from the kind's own, and hands each flat
//! group to serde (`deny_unknown_fields`), so unknown keys and type errors come back with the
//! span of the offending key or value. Range and cross-field checks run on the typed structs through
//! [`Check`], which finds the value's position by key.

use std::fmt::Display;
use std::ops::RangeInclusive;

use panoptes_proto::Stream;
use panoptes_proto::sched::{SchedPolicy, check_cpus};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::error::{ConfigError, ErrorKind};
use crate::graph::{self, NodeInfo};
use crate::plugin::{PLUGIN_KINDS, PluginConfig};
use crate::qos::{QosConfig, QosTable};
use crate::source::{SOURCE_KINDS, SourceConfig};
use crate::{Config, DaemonConfig};

/// Keys every `[[source]]` table may have besides its kind's, in the order error messages list
/// them.
const SOURCE_COMMON_KEYS: &[&str] = &["name", "kind", "enabled", "qos", "sched", "cpus"];
/// Keys every `[[plugin]]` table may have besides its kind's.
const PLUGIN_COMMON_KEYS: &[&str] = &["name", "kind", "enabled", "input", "qos", "sched", "cpus"];
/// Top-level keys.
const TOP_LEVEL_KEYS: &[&str] = &["daemon", "source", "plugin"];

/// What a kind of source or plugin is, statically: the one trait a new kind implements.
pub(crate) trait KindParams: DeserializeOwned + Default {
    /// The `kind = "..."` value.
    const KIND: &'static str;
    /// Streams a node of this kind publishes.
    const PRODUCES: &'static [Stream];
    /// The stream a plugin of this kind reads from its `input` (`None` for sources).
    const CONSUMES: Option<Stream>;
    /// Whether a plugin of this kind reads several inputs (`input = ["a", "b", ...]`).
    const MULTI_INPUT: bool = false;
    /// Most inputs `input = [...]` may list (a kind that is not multi-input but accepts an
    /// array of up to this many is started as a multi-input plugin when given more than one).
    const MAX_INPUTS: usize = if Self::MULTI_INPUT { usize::MAX } else { 1 };
    /// Range and cross-field checks; report problems through `check`.
    fn validate(&self, check: &mut Check<'_>);
}

/// Static description of a kind, shared by the registry and the typed enums.
#[derive(Debug, Clone, Copy)]
pub(crate) struct KindMeta {
    pub(crate) kind: &'static str,
    pub(crate) produces: &'static [Stream],
    pub(crate) consumes: Option<Stream>,
    pub(crate) multi_input: bool,
    pub(crate) max_inputs: usize,
}

impl KindMeta {
    pub(crate) const fn of<T: KindParams>() -> KindMeta {
        KindMeta {
            kind: T::KIND,
            produces: T::PRODUCES,
            consumes: T::CONSUMES,
            multi_input: T::MULTI_INPUT,
            max_inputs: T::MAX_INPUTS,
        }
    }
}

/// Parses a kind's own keys out of a node table into the typed enum `K`.
type ParseKind<K> = fn(&mut Parser<'_>, DeTable<'_>, usize, &str, &[&str]) -> Option<K>;

/// One line of a kind registry ([`SOURCE_KINDS`], [`PLUGIN_KINDS`]).
pub(crate) struct Registered<K> {
    pub(crate) meta: KindMeta,
    /// The kind's own keys, in declaration order.
    #[cfg_attr(not(test), allow(dead_code, reason = "read by the documentation test"))]
    pub(crate) fields: fn() -> &'static [&'static str],
    parse: ParseKind<K>,
}

/// The registry entry of kind `T`, wrapped into `K` (`SourceKind` or `PluginKind`).
pub(crate) const fn register<T: KindParams, K: From<T>>() -> Registered<K> {
    Registered {
        meta: KindMeta::of::<T>(),
        fields: fields_of::<T>,
        parse: parse_kind::<T, K>,
    }
}

fn parse_kind<T: KindParams, K: From<T>>(
    parser: &mut Parser<'_>,
    table: DeTable<'_>,
    header: usize,
    path: &str,
    extra_keys: &[&str],
) -> Option<K> {
    let (params, index) = parser.flat::<T>(table, header, path, extra_keys)?;
    let mut check = Check::new(path, &index);
    params.validate(&mut check);
    parser.absorb(check);
    Some(K::from(params))
}

/// The field names serde derived for struct `T` (captured from `deserialize_struct`).
pub(crate) fn fields_of<T: DeserializeOwned>() -> &'static [&'static str] {
    use serde::de::{Error as _, Visitor, value::Error};

    struct Grab<'a>(&'a mut &'static [&'static str]);

    impl<'de> serde::Deserializer<'de> for Grab<'_> {
        type Error = Error;

        fn deserialize_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Error> {
            Err(Error::custom("not a struct"))
        }

        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _name: &'static str,
            fields: &'static [&'static str],
            _visitor: V,
        ) -> Result<V::Value, Error> {
            *self.0 = fields;
            Err(Error::custom("fields captured"))
        }

        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
            option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
            ignored_any
        }
    }

    let mut fields: &'static [&'static str] = &[];
    // The error is the expected outcome: all we want is the captured field list.
    let _ = T::deserialize(Grab(&mut fields));
    fields
}

/// Keys and positions of one table, kept after the table itself moved into serde.
#[derive(Debug)]
pub(crate) struct TableIndex {
    /// Where the table starts (its `[header]`, or `{` of an inline table).
    header: usize,
    /// `(key, key offset, value span)` per entry.
    entries: Vec<(String, usize, std::ops::Range<usize>)>,
}

impl TableIndex {
    fn new(table: &DeTable<'_>, header: usize) -> TableIndex {
        TableIndex {
            header,
            entries: table
                .iter()
                .map(|(k, v)| (k.get_ref().to_string(), k.span().start, v.span()))
                .collect(),
        }
    }

    fn entry(&self, key: &str) -> Option<&(String, usize, std::ops::Range<usize>)> {
        self.entries.iter().find(|(k, _, _)| k == key)
    }

    /// Whether the file sets `key`.
    pub(crate) fn has(&self, key: &str) -> bool {
        self.entry(key).is_some()
    }

    /// Where `key`'s value starts, or the table's header when the key is absent.
    fn value_offset(&self, key: &str) -> usize {
        self.entry(key).map_or(self.header, |(_, _, v)| v.start)
    }

    /// Where `key` itself starts, or the table's header when the key is absent.
    fn key_offset(&self, key: &str) -> usize {
        self.entry(key).map_or(self.header, |(_, k, _)| *k)
    }

    /// The key whose value contains `offset`.
    fn key_at(&self, offset: usize) -> Option<&str> {
        self.entries
            .iter()
            .find(|(_, k, v)| *k == offset || v.contains(&offset))
            .map(|(k, _, _)| k.as_str())
    }
}

/// Collects range and cross-field problems of one table, by key.
#[derive(Debug)]
pub(crate) struct Check<'a> {
    path: &'a str,
    index: &'a TableIndex,
    found: Vec<(usize, String, String)>,
}

impl<'a> Check<'a> {
    fn new(path: &'a str, index: &'a TableIndex) -> Check<'a> {
        Check {
            path,
            index,
            found: Vec::new(),
        }
    }

    /// Whether the file sets `key` (as opposed to the default applying).
    pub(crate) fn has(&self, key: &str) -> bool {
        self.index.has(key)
    }

    /// Reports `key` unless `value` lies in `range`; returns whether it does.
    pub(crate) fn range<T: PartialOrd + Display>(
        &mut self,
        key: &str,
        value: T,
        range: RangeInclusive<T>,
    ) -> bool {
        if range.contains(&value) {
            true
        } else {
            self.fail(
                key,
                format!(
                    "must be between {} and {} (got {value})",
                    range.start(),
                    range.end()
                ),
            );
            false
        }
    }

    /// Reports a problem with `key`, at its value (or at the table when the key is absent).
    pub(crate) fn fail(&mut self, key: &str, reason: impl Into<String>) {
        self.found.push((
            self.index.value_offset(key),
            join(self.path, key),
            reason.into(),
        ));
    }
}

/// Whether `key` can be written unquoted in TOML.
fn is_bare(key: &str) -> bool {
    !key.is_empty()
        && key
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// `prefix.key`, quoting keys that are not bare TOML keys.
pub(crate) fn join(prefix: &str, key: &str) -> String {
    let key = if is_bare(key) {
        key.to_owned()
    } else {
        format!("{key:?}")
    };
    if prefix.is_empty() {
        key
    } else {
        format!("{prefix}.{key}")
    }
}

/// The keys a `[[source]]`/`[[plugin]]` table shares whatever its kind (`kind` and `qos` are
/// read separately).
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct NodeCommon {
    name: Option<String>,
    enabled: Option<bool>,
    input: Option<InputKey>,
    /// `sched = "fifo:50"`: checked by [`NodeCommon::sched_and_cpus`].
    sched: Option<String>,
    /// `cpus = [0, 1]`.
    cpus: Option<Vec<i64>>,
}

impl NodeCommon {
    /// The parsed `sched` and `cpus`, or `None` after reporting a bad value through `check`.
    fn sched_and_cpus(
        &self,
        check: &mut Check<'_>,
    ) -> Option<(Option<SchedPolicy>, Option<Vec<usize>>)> {
        let mut ok = true;
        let sched = match self.sched.as_deref().map(str::parse::<SchedPolicy>) {
            None => None,
            Some(Ok(policy)) => Some(policy),
            Some(Err(e)) => {
                check.fail("sched", e.to_string());
                ok = false;
                None
            }
        };
        let cpus = match self.cpus.as_deref().map(check_cpus) {
            None => None,
            Some(Ok(cpus)) => Some(cpus),
            Some(Err(e)) => {
                check.fail("cpus", e.to_string());
                ok = false;
                None
            }
        };
        ok.then_some((sched, cpus))
    }
}

/// `input = "a"`, or for kinds that read several inputs, `input = ["a", "b", ...]`.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
#[allow(
    dead_code,
    reason = "serde checks the type; the names are read from the spanned tree with positions"
)]
enum InputKey {
    One(String),
    Many(Vec<String>),
}

/// A node table after the walk: what the typed config needs, when everything parsed.
struct NodeParts<K> {
    name: String,
    enabled: bool,
    input: Option<String>,
    /// Every input (`[input]` for a single one).
    inputs: Vec<String>,
    qos: QosTable,
    sched: Option<SchedPolicy>,
    cpus: Option<Vec<usize>>,
    kind: K,
}

/// The walk's state: the text (for positions) and the problems found so far.
pub(crate) struct Parser<'a> {
    text: &'a str,
    origin: &'a str,
    errors: Vec<ConfigError>,
}

/// Parses and validates `text`; every problem found, in file order, on failure.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Config, Vec<ConfigError>> {
    let mut parser = Parser {
        text,
        origin,
        errors: Vec::new(),
    };
    let root = match DeTable::parse(text) {
        Ok(root) => root,
        Err(e) => return Err(vec![parser.syntax_error(&e)]),
    };

    let mut daemon = DaemonConfig::default();
    let mut sources = Vec::new();
    let mut plugins = Vec::new();
    let mut nodes = Vec::new();
    let mut complete = true;

    for (key, value) in root.into_inner() {
        match key.get_ref().as_ref() {
            "daemon" => match parser.daemon(value) {
                Some(d) => daemon = d,
                None => complete = false,
            },
            "source" => {
                for (index, table, header) in parser.array_of_tables("source", value) {
                    match parser.node("source", index, table, header, SOURCE_KINDS, &mut nodes) {
                        Some(n) => sources.push(SourceConfig {
                            name: n.name,
                            enabled: n.enabled,
                            qos: n.qos,
                            sched: n.sched,
                            cpus: n.cpus,
                            kind: n.kind,
                        }),
                        None => complete = false,
                    }
                }
            }
            "plugin" => {
                for (index, table, header) in parser.array_of_tables("plugin", value) {
                    match parser.node("plugin", index, table, header, PLUGIN_KINDS, &mut nodes) {
                        Some(n) => plugins.push(PluginConfig {
                            name: n.name,
                            enabled: n.enabled,
                            input: n.input.unwrap_or_default(),
                            inputs: n.inputs,
                            qos: n.qos,
                            sched: n.sched,
                            cpus: n.cpus,
                            kind: n.kind,
                        }),
                        None => complete = false,
                    }
                }
            }
            other => parser.error(
                ErrorKind::Schema,
                key.span().start,
                join("", other),
                format!(
                    "unknown top-level key `{other}`; expected one of: {}",
                    TOP_LEVEL_KEYS.join(", ")
                ),
            ),
        }
    }

    graph::check(&mut parser, &nodes);

    // Relative file names in plugin tables (calibrations) are taken from the file's directory.
    if origin != crate::BUILTIN_ORIGIN
        && let Some(base) = std::path::Path::new(origin).parent()
    {
        for plugin in &mut plugins {
            plugin.kind.resolve_paths(base);
        }
    }

    if parser.errors.is_empty() && complete {
        Ok(Config {
            daemon,
            sources,
            plugins,
            origin: origin.to_owned(),
        })
    } else {
        let mut errors = parser.errors;
        // Stable: problems at the same place keep the order they were found in.
        errors.sort_by_key(|e| (e.line, e.column));
        Err(errors)
    }
}

impl<'a> Parser<'a> {
    pub(crate) fn error(
        &mut self,
        kind: ErrorKind,
        offset: usize,
        key_path: impl Into<String>,
        reason: impl Into<String>,
    ) {
        self.errors.push(ConfigError::at(
            kind,
            self.origin,
            self.text,
            offset,
            key_path,
            reason,
        ));
    }

    fn absorb(&mut self, check: Check<'_>) {
        for (offset, key_path, reason) in check.found {
            self.error(ErrorKind::Invalid, offset, key_path, reason);
        }
    }

    fn syntax_error(&self, error: &toml::de::Error) -> ConfigError {
        let span = error.span().unwrap_or(0..0);
        let offset = span.start.min(self.text.len());
        let line_start = self.text[..offset].rfind('\n').map_or(0, |i| i + 1);
        let key_path = if self.text[line_start..].trim_start().starts_with('[') {
            // A broken or duplicate table header: name the table it means.
            header_path(self.text, line_start)
        } else {
            // Parse again, recovering, only to name the key closest to the problem.
            let (tree, _) = DeTable::parse_recoverable(self.text);
            let mut best = None;
            closest_key(tree.get_ref(), "", offset, &mut best);
            let closest = best.map(|(_, path)| path);
            let token = self.text.get(span.clone()).unwrap_or("");
            match closest {
                // The second occurrence of a key: a sibling of the first key found before it.
                Some(path) if error.message().starts_with("duplicate key") && is_bare(token) => {
                    let parent = path.rsplit_once('.').map_or("", |(parent, _)| parent);
                    join(parent, token)
                }
                Some(path) => path,
                None => "<toml>".to_owned(),
            }
        };
        ConfigError::at(
            ErrorKind::Syntax,
            self.origin,
            self.text,
            offset,
            key_path,
            error.message().trim_end(),
        )
    }

    /// Deserializes a flat table into `T`, reporting serde's complaint with its position.
    /// `extra_keys` are the keys the table also accepts outside `T` (for the "expected one of"
    /// list of an unknown key).
    fn flat<T: DeserializeOwned>(
        &mut self,
        table: DeTable<'_>,
        header: usize,
        path: &str,
        extra_keys: &[&str],
    ) -> Option<(T, TableIndex)> {
        let index = TableIndex::new(&table, header);
        let de = toml::de::Deserializer::from(Spanned::new(header..header, table));
        match T::deserialize(de) {
            Ok(value) => Some((value, index)),
            Err(e) => {
                let offset = e.span().map_or(header, |s| s.start);
                let message = e.message();
                if let Some(key) = backticked(message, "unknown field `") {
                    let known: Vec<&str> =
                        extra_keys.iter().chain(fields_of::<T>()).copied().collect();
                    self.error(
                        ErrorKind::Schema,
                        index.key_offset(key),
                        join(path, key),
                        format!("unknown key `{key}`; expected one of: {}", known.join(", ")),
                    );
                } else if let Some(key) = backticked(message, "missing field `") {
                    self.error(
                        ErrorKind::Schema,
                        header,
                        join(path, key),
                        format!("missing key `{key}`"),
                    );
                } else {
                    let key_path = index
                        .key_at(offset)
                        .map_or_else(|| path.to_owned(), |k| join(path, k));
                    self.error(ErrorKind::Schema, offset, key_path, message);
                }
                None
            }
        }
    }

    fn daemon(&mut self, value: Spanned<DeValue<'_>>) -> Option<DaemonConfig> {
        let span = value.span();
        match value.into_inner() {
            DeValue::Table(table) => {
                let (daemon, index) =
                    self.flat::<DaemonConfig>(table, span.start, "daemon", &[])?;
                let mut check = Check::new("daemon", &index);
                daemon.validate(&mut check);
                self.absorb(check);
                Some(daemon)
            }
            other => {
                self.error(
                    ErrorKind::Schema,
                    span.start,
                    "daemon",
                    format!("expected a table ([daemon]), found {}", other.type_str()),
                );
                None
            }
        }
    }

    /// The tables of `[[section]]`: `(index, table, header offset)`.
    fn array_of_tables<'i>(
        &mut self,
        section: &str,
        value: Spanned<DeValue<'i>>,
    ) -> Vec<(usize, DeTable<'i>, usize)> {
        let span = value.span();
        match value.into_inner() {
            DeValue::Array(array) => {
                let mut tables = Vec::new();
                for (index, element) in array.into_iter().enumerate() {
                    let start = element.span().start;
                    match element.into_inner() {
                        DeValue::Table(table) => tables.push((index, table, start)),
                        other => self.error(
                            ErrorKind::Schema,
                            start,
                            format!("{section}[{index}]"),
                            format!("expected a table, found {}", other.type_str()),
                        ),
                    }
                }
                tables
            }
            DeValue::Table(_) => {
                self.error(
                    ErrorKind::Schema,
                    span.start,
                    section,
                    format!("expected an array of tables: write [[{section}]], not [{section}]"),
                );
                Vec::new()
            }
            other => {
                self.error(
                    ErrorKind::Schema,
                    span.start,
                    section,
                    format!(
                        "expected an array of tables ([[{section}]]), found {}",
                        other.type_str()
                    ),
                );
                Vec::new()
            }
        }
    }

    /// One `[[source]]` or `[[plugin]]` table. Records what cross-node checks need in `nodes`
    /// even when the table has problems, so one mistake does not cascade.
    fn node<K>(
        &mut self,
        section: &'static str,
        index: usize,
        table: DeTable<'_>,
        header: usize,
        registry: &[Registered<K>],
        nodes: &mut Vec<NodeInfo>,
    ) -> Option<NodeParts<K>> {
        let path = format!("{section}[{index}]");
        let is_plugin = section == "plugin";
        let common_keys = if is_plugin {
            PLUGIN_COMMON_KEYS
        } else {
            SOURCE_COMMON_KEYS
        };

        // 1. The kind decides everything else, so it is read first.
        let registered = self.kind(section, &path, &table, header, registry);
        let meta = registered.map(|r| r.meta);

        // 2. Split shared keys from the kind's own.
        let mut common = DeTable::new();
        let mut own = DeTable::new();
        let mut qos_entry = None;
        for (key, value) in table {
            if key.get_ref() == "kind" {
                // Read above.
            } else if key.get_ref() == "qos" {
                qos_entry = Some(value);
            } else if common_keys.contains(&key.get_ref().as_ref()) {
                common.insert(key, value);
            } else {
                own.insert(key, value);
            }
        }

        // 3. Shared keys. Their types are checked by serde; when that fails the node still
        // takes part in the cross-node checks under the names the table gives, so that one
        // mistake does not cascade into "no such input" elsewhere.
        let index = TableIndex::new(&common, header);
        let string = |key: &str| {
            common.get(key).and_then(|v| match v.get_ref() {
                DeValue::String(s) => Some((s.to_string(), v.span().start)),
                _ => None,
            })
        };
        let name = string("name");
        let mut input = string("input");
        // `input = ["a", "b", ...]`: the first is `input`, all of them are `inputs`.
        let mut more_inputs = Vec::new();
        if let Some(DeValue::Array(items)) = common.get("input").map(|v| v.get_ref()) {
            let listed: Vec<(String, usize)> = items
                .iter()
                .filter_map(|v| match v.get_ref() {
                    DeValue::String(s) => Some((s.to_string(), v.span().start)),
                    _ => None,
                })
                .collect();
            let at = common.get("input").map_or(header, |v| v.span().start);
            if listed.is_empty() || listed.len() != items.len() {
                self.error(
                    ErrorKind::Schema,
                    at,
                    join(&path, "input"),
                    "must be a node name or a non-empty array of node names",
                );
            } else if listed.len() > meta.map_or(1, |m| m.max_inputs) {
                let max = meta.map_or(1, |m| m.max_inputs);
                self.error(
                    ErrorKind::Invalid,
                    at,
                    join(&path, "input"),
                    if max == 1 {
                        format!(
                            "kind `{}` reads one input (a name, not an array)",
                            meta.map_or("?", |m| m.kind)
                        )
                    } else {
                        format!(
                            "kind `{}` reads at most {max} inputs (got {})",
                            meta.map_or("?", |m| m.kind),
                            listed.len()
                        )
                    },
                );
            } else {
                input = listed.first().cloned();
                more_inputs = listed[1..].to_vec();
            }
        }
        let common = self.flat::<NodeCommon>(common, header, &path, &[]);
        let mut ok = common.is_some();
        let mut sched_and_cpus = (None, None);
        if let Some((c, index)) = &common {
            let mut check = Check::new(&path, index);
            match c.sched_and_cpus(&mut check) {
                Some(parsed) => sched_and_cpus = parsed,
                None => ok = false,
            }
            self.absorb(check);
        }
        match &name {
            Some((name, offset)) => {
                if let Some(reason) = graph::name_problem(name) {
                    self.error(ErrorKind::Invalid, *offset, join(&path, "name"), reason);
                }
            }
            None => {
                if !index.has("name") {
                    self.error(ErrorKind::Schema, header, &path, "missing key `name`");
                }
                ok = false;
            }
        }
        if is_plugin && input.is_none() {
            if !index.has("input") {
                self.error(
                    ErrorKind::Schema,
                    header,
                    &path,
                    "missing key `input` (the name of the source or plugin to read)",
                );
            }
            ok = false;
        }
        if let Some((name, name_offset)) = &name {
            nodes.push(NodeInfo {
                path: path.clone(),
                name: name.clone(),
                name_offset: *name_offset,
                meta,
                input: input.clone(),
                more_inputs: more_inputs.clone(),
            });
        }

        // 4. The kind's own keys.
        let kind = registered.and_then(|r| (r.parse)(self, own, header, &path, common_keys));

        // 5. Per-stream QoS.
        let qos = match qos_entry {
            Some(value) => self.qos(&path, value, meta),
            None => Some(QosTable::default()),
        };

        match (ok, common, kind, qos) {
            (
                true,
                Some((
                    NodeCommon {
                        name: Some(name),
                        enabled,
                        ..
                    },
                    _,
                )),
                Some(kind),
                Some(qos),
            ) => Some(NodeParts {
                name,
                enabled: enabled.unwrap_or(true),
                inputs: input
                    .iter()
                    .chain(&more_inputs)
                    .map(|(n, _)| n.clone())
                    .collect(),
                input: input.map(|(n, _)| n),
                qos,
                sched: sched_and_cpus.0,
                cpus: sched_and_cpus.1,
                kind,
            }),
            _ => None,
        }
    }

    /// Reads and looks up the `kind` key of a node table.
    fn kind<'r, K>(
        &mut self,
        section: &str,
        path: &str,
        table: &DeTable<'_>,
        header: usize,
        registry: &'r [Registered<K>],
    ) -> Option<&'r Registered<K>> {
        let known = || {
            registry
                .iter()
                .map(|r| r.meta.kind)
                .collect::<Vec<_>>()
                .join(", ")
        };
        let Some(value) = table.get("kind") else {
            self.error(
                ErrorKind::Schema,
                header,
                path,
                format!("missing key `kind` (one of: {})", known()),
            );
            return None;
        };
        let offset = value.span().start;
        let DeValue::String(kind) = value.get_ref() else {
            self.error(
                ErrorKind::Schema,
                offset,
                join(path, "kind"),
                format!("expected a string, found {}", value.get_ref().type_str()),
            );
            return None;
        };
        if let Some(registered) = registry.iter().find(|r| r.meta.kind == kind.as_ref()) {
            return Some(registered);
        }
        let other_section = if section == "source" {
            "plugin"
        } else {
            "source"
        };
        let elsewhere = if other_section == "plugin" {
            PLUGIN_KINDS.iter().any(|r| r.meta.kind == kind.as_ref())
        } else {
            SOURCE_KINDS.iter().any(|r| r.meta.kind == kind.as_ref())
        };
        let hint = if elsewhere {
            format!(" (`{kind}` is a {other_section} kind: declare it under [[{other_section}]])")
        } else {
            String::new()
        };
        self.error(
            ErrorKind::Schema,
            offset,
            join(path, "kind"),
            format!(
                "unknown {section} kind `{kind}`{hint}; known {section} kinds: {}",
                known()
            ),
        );
        None
    }

    /// The `qos` subtable: one table per stream the node produces.
    fn qos(
        &mut self,
        path: &str,
        value: Spanned<DeValue<'_>>,
        meta: Option<KindMeta>,
    ) -> Option<QosTable> {
        let qos_path = join(path, "qos");
        let span = value.span();
        let table = match value.into_inner() {
            DeValue::Table(table) => table,
            other => {
                self.error(
                    ErrorKind::Schema,
                    span.start,
                    qos_path,
                    format!(
                        "expected a table of per-stream QoS ([{}.qos.frames], ...), found {}",
                        path.split('[').next().unwrap_or(path),
                        other.type_str()
                    ),
                );
                return None;
            }
        };
        let mut qos = QosTable::default();
        let mut ok = true;
        for (key, value) in table {
            let stream_path = join(&qos_path, key.get_ref());
            let key_offset = key.span().start;
            let Some(stream) = Stream::parse(key.get_ref()) else {
                let streams: Vec<&str> = Stream::ALL.iter().map(|s| s.as_str()).collect();
                self.error(
                    ErrorKind::Schema,
                    key_offset,
                    stream_path,
                    format!(
                        "unknown stream `{}`; expected one of: {}",
                        key.get_ref(),
                        streams.join(", ")
                    ),
                );
                ok = false;
                continue;
            };
            if let Some(meta) = meta
                && !meta.produces.contains(&stream)
            {
                let produces: Vec<&str> = meta.produces.iter().map(|s| s.as_str()).collect();
                self.error(
                    ErrorKind::Invalid,
                    key_offset,
                    stream_path,
                    format!(
                        "QoS for `{stream}`, which kind `{}` does not produce (it produces: {})",
                        meta.kind,
                        produces.join(", ")
                    ),
                );
                ok = false;
                continue;
            }
            let span = value.span();
            match value.into_inner() {
                DeValue::Table(table) => {
                    match self.flat::<QosConfig>(table, span.start, &stream_path, &[]) {
                        Some((config, index)) => {
                            let mut check = Check::new(&stream_path, &index);
                            config.validate(&mut check);
                            self.absorb(check);
                            qos.set(stream, config);
                        }
                        None => ok = false,
                    }
                }
                other => {
                    self.error(
                        ErrorKind::Schema,
                        span.start,
                        stream_path,
                        format!("expected a table, found {}", other.type_str()),
                    );
                    ok = false;
                }
            }
        }
        ok.then_some(qos)
    }
}

/// `name` in `` prefix`name`... ``.
fn backticked<'m>(message: &'m str, prefix: &str) -> Option<&'m str> {
    let rest = message.strip_prefix(prefix)?;
    rest.split_once('`').map(|(key, _)| key)
}

/// The key path of the table header on the line starting at `line_start`: `daemon`,
/// `source.qos.frames`, or `source[2]` for the third `[[source]]`.
fn header_path(text: &str, line_start: usize) -> String {
    let name_of = |line: &str| -> Option<(bool, String)> {
        let line = line.trim_start();
        let array = line.starts_with("[[");
        let inner = line.trim_start_matches('[');
        let name = inner.split(']').next().unwrap_or("").trim();
        (line.starts_with('[') && !name.is_empty()).then(|| (array, name.to_owned()))
    };
    let line = text[line_start..].lines().next().unwrap_or("");
    match name_of(line) {
        Some((true, name)) => {
            let before = text[..line_start]
                .lines()
                .filter_map(name_of)
                .filter(|(array, n)| *array && *n == name)
                .count();
            format!("{name}[{before}]")
        }
        Some((false, name)) => name,
        None => "<toml>".to_owned(),
    }
}

/// The key path whose key starts last at or before `offset` (deepest on ties).
fn closest_key(
    table: &DeTable<'_>,
    prefix: &str,
    offset: usize,
    best: &mut Option<(usize, String)>,
) {
    let consider = |start: usize, path: &str, best: &mut Option<(usize, String)>| {
        if start <= offset && best.as_ref().is_none_or(|(b, _)| start >= *b) {
            *best = Some((start, path.to_owned()));
        }
    };
    for (key, value) in table.iter() {
        if key.get_ref().is_empty() {
            // What recovery makes of a missing key: nothing to name.
            continue;
        }
        let path = join(prefix, key.get_ref());
        match value.get_ref() {
            DeValue::Array(array) if array.iter().any(|e| e.get_ref().is_table()) => {
                for (i, element) in array.iter().enumerate() {
                    let element_path = format!("{path}[{i}]");
                    consider(element.span().start, &element_path, best);
                    if let DeValue::Table(t) = element.get_ref() {
                        closest_key(t, &element_path, offset, best);
                    }
                }
            }
            DeValue::Table(t) => {
                consider(key.span().start, &path, best);
                closest_key(t, &path, offset, best);
            }
            _ => consider(key.span().start, &path, best),
        }
    }
}
