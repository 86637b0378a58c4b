//! The IOHeader's XML description (dv-processing's configuration tree): the streams
//! [`parse_description`] reads from it and the description [`description_xml`] writes.

use super::{Compression, StreamInfo, StreamKind};
use crate::Geometry;

/// Extracts the streams from the XML description: `outInfo/<id>/typeIdentifier` and
/// `outInfo/<id>/info/sizeX|sizeY`. Tolerant: unknown nodes and attributes are ignored.
pub(super) fn parse_description(xml: &str) -> Vec<StreamInfo> {
    let mut streams: Vec<StreamInfo> = Vec::new();
    let mut stack: Vec<String> = Vec::new();
    let mut rest = xml;
    while let Some(lt) = rest.find('<') {
        rest = &rest[lt + 1..];
        let Some(gt) = rest.find('>') else { break };
        let tag = &rest[..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix("/") {
            if name.trim() == "node" {
                stack.pop();
            }
        } else if tag.starts_with("node") {
            let name = xml_attr(tag, "name").unwrap_or_default();
            if !tag.ends_with('/') {
                stack.push(name);
            }
        } else if tag.starts_with("attr") {
            let key = xml_attr(tag, "key").unwrap_or_default();
            let end = rest.find('<').unwrap_or(rest.len());
            let value = xml_unescape(rest[..end].trim());
            let depth = stack.iter().position(|n| n == "outInfo");
            let Some(d) = depth else { continue };
            let path = &stack[d + 1..];
            let Some(id) = path.first().and_then(|s| s.parse::<i32>().ok()) else {
                continue;
            };
            let idx = match streams.iter().position(|s| s.id == id) {
                Some(i) => i,
                None => {
                    streams.push(StreamInfo {
                        id,
                        kind: StreamKind::Other(String::new()),
                        width: 0,
                        height: 0,
                    });
                    streams.len() - 1
                }
            };
            let s = &mut streams[idx];
            match (path.len(), path.get(1).map(String::as_str), key.as_str()) {
                (1, _, "typeIdentifier") => s.kind = StreamKind::from_identifier(&value),
                (2, Some("info"), "sizeX") => s.width = value.parse().unwrap_or(0),
                (2, Some("info"), "sizeY") => s.height = value.parse().unwrap_or(0),
                _ => {}
            }
        }
    }
    streams.retain(|s| s.kind != StreamKind::Other(String::new()));
    streams
}

fn xml_attr(tag: &str, name: &str) -> Option<String> {
    let pat = format!("{name}=\"");
    let start = tag.find(&pat)? + pat.len();
    let len = tag[start..].find('"')?;
    Some(xml_unescape(&tag[start..start + len]))
}

fn xml_unescape(s: &str) -> String {
    if !s.contains('&') {
        return s.to_owned();
    }
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

pub(super) fn description_xml(
    geometry: Geometry,
    streams: &[StreamKind],
    compression: Compression,
) -> String {
    let mut x =
        String::from("<dv version=\"2.0\">\n    <node name=\"outInfo\" path=\"/outInfo/\">\n");
    for (id, kind) in streams.iter().enumerate() {
        let (output, description) = match kind {
            StreamKind::Events => ("events", "Array of events (polarity ON/OFF)."),
            StreamKind::Frames => ("frames", "Standard frame (8-bit image)."),
            StreamKind::Imu => ("imu", "Inertial Measurement Unit data samples."),
            StreamKind::Triggers => ("triggers", "External triggers and special signals."),
            StreamKind::Other(_) => ("other", "Custom data type output."),
        };
        let p = format!("/outInfo/{id}/");
        x += &format!("        <node name=\"{id}\" path=\"{p}\">\n");
        let attr = |k: &str, v: &str| {
            format!(
                "            <attr key=\"{k}\" type=\"string\">{}</attr>\n",
                xml_escape(v)
            )
        };
        x += &attr("compression", compression.name());
        x += &attr("originalModuleName", "panoptes");
        x += &attr("originalOutputName", output);
        x += &attr("typeDescription", description);
        x += &attr("typeIdentifier", kind.identifier());
        x += &format!("            <node name=\"info\" path=\"{p}info/\">\n");
        if matches!(kind, StreamKind::Events | StreamKind::Frames) {
            x += &format!(
                "                <attr key=\"sizeX\" type=\"int\">{}</attr>\n",
                geometry.width
            );
            x += &format!(
                "                <attr key=\"sizeY\" type=\"int\">{}</attr>\n",
                geometry.height
            );
        }
        x += "                <attr key=\"source\" type=\"string\">panoptes</attr>\n";
        x += "            </node>\n        </node>\n";
    }
    x += "    </node>\n</dv>\n";
    x
}
