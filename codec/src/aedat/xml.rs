//! The IOHeader's XML description (dv-processing's configuration tree): the streams
//! [`parse_description`] reads from it (with `roxmltree`) and the description
//! [`description_xml`] writes.
//!
//! ```xml
//! <dv version="2.0">
//!     <node name="outInfo" path="/outInfo/">
//!         <node name="0" path="/outInfo/0/">
//!             <attr key="typeIdentifier" type="string">EVTS</attr>
//!             <node name="info" path="/outInfo/0/info/">
//!                 <attr key="sizeX" type="int">640</attr>
//!                 <attr key="sizeY" type="int">480</attr>
//!             </node>
//!         </node>
//!     </node>
//! </dv>
//! ```

use super::{Compression, OutputStream, StreamInfo, StreamKind};

/// A description that is not well-formed XML.
#[derive(Debug)]
pub(super) struct XmlError {
    /// Byte in the description where the parser stopped.
    pub(super) at: usize,
    /// The parser's message, with the line and column.
    pub(super) error: roxmltree::Error,
}

/// Extracts the streams from the XML description: `outInfo/<id>/typeIdentifier` and
/// `outInfo/<id>/info/sizeX|sizeY`. Unknown elements and attributes are ignored; a stream
/// without a type identifier is left out. An empty description declares no stream.
///
/// # Errors
/// The description is not well-formed XML.
pub(super) fn parse_description(xml: &str) -> Result<Vec<StreamInfo>, XmlError> {
    if xml.trim().is_empty() {
        return Ok(Vec::new());
    }
    let doc = roxmltree::Document::parse(xml).map_err(|error| XmlError {
        at: match error {
            // Reported at 1:1: it is found at the end.
            roxmltree::Error::UnclosedRootNode => xml.len(),
            _ => byte_of(xml, error.pos()),
        },
        error,
    })?;
    let mut streams: Vec<StreamInfo> = Vec::new();
    // The `node` elements enclosing the current element, outermost first: where each ends in
    // the text, and its `name`.
    let mut stack: Vec<(usize, &str)> = Vec::new();
    for e in doc.descendants().filter(roxmltree::Node::is_element) {
        let start = e.range().start;
        while stack.last().is_some_and(|&(end, _)| end <= start) {
            stack.pop();
        }
        if e.has_tag_name("node") {
            stack.push((e.range().end, e.attribute("name").unwrap_or_default()));
            continue;
        }
        if !e.has_tag_name("attr") {
            continue;
        }
        let Some(d) = stack.iter().position(|&(_, name)| name == "outInfo") else {
            continue;
        };
        let path = &stack[d + 1..];
        let Some(id) = path.first().and_then(|(_, name)| name.parse::<i32>().ok()) else {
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
        let key = e.attribute("key").unwrap_or_default();
        let value = e.text().unwrap_or_default().trim();
        match (path.len(), path.get(1).map(|&(_, name)| name), key) {
            (1, _, "typeIdentifier") => s.kind = StreamKind::from_identifier(value),
            (2, Some("info"), "sizeX") => s.width = value.parse().unwrap_or(0),
            (2, Some("info"), "sizeY") => s.height = value.parse().unwrap_or(0),
            _ => {}
        }
    }
    streams.retain(|s| s.kind != StreamKind::Other(String::new()));
    Ok(streams)
}

/// The byte of `xml` at a parser position (1-based line, 1-based column in characters).
fn byte_of(xml: &str, pos: roxmltree::TextPos) -> usize {
    let line_start = match (pos.row as usize).checked_sub(2) {
        None => 0,
        Some(newlines) => xml
            .match_indices('\n')
            .nth(newlines)
            .map_or(xml.len(), |(i, _)| i + 1),
    };
    let line = &xml[line_start..];
    let col = (pos.col as usize).saturating_sub(1);
    line_start + line.char_indices().nth(col).map_or(line.len(), |(i, _)| i)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The description of a file of `streams` (stream `i` is `streams[i]`), as dv-processing's
/// camera writers write it: per stream its output name, type, and in `info` the sensor size
/// (events and frames) and the camera it comes from (`source`).
pub(super) fn description_xml(streams: &[OutputStream], compression: Compression) -> String {
    let mut x =
        String::from("<dv version=\"2.0\">\n    <node name=\"outInfo\" path=\"/outInfo/\">\n");
    for (id, stream) in streams.iter().enumerate() {
        let kind = &stream.kind;
        let description = match kind {
            StreamKind::Events => "Array of events (polarity ON/OFF).",
            StreamKind::Frames => "Standard frame (8-bit image).",
            StreamKind::Imu => "Inertial Measurement Unit data samples.",
            StreamKind::Triggers => "External triggers and special signals.",
            StreamKind::Other(_) => "Custom data type output.",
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
        x += &attr("originalOutputName", &stream.name);
        x += &attr("typeDescription", description);
        x += &attr("typeIdentifier", kind.identifier());
        x += &format!("            <node name=\"info\" path=\"{p}info/\">\n");
        if matches!(kind, StreamKind::Events | StreamKind::Frames) {
            x += &format!(
                "                <attr key=\"sizeX\" type=\"int\">{}</attr>\n",
                stream.geometry.width
            );
            x += &format!(
                "                <attr key=\"sizeY\" type=\"int\">{}</attr>\n",
                stream.geometry.height
            );
        }
        x += &format!(
            "                <attr key=\"source\" type=\"string\">{}</attr>\n",
            xml_escape(&stream.source)
        );
        x += "            </node>\n        </node>\n";
    }
    x += "    </node>\n</dv>\n";
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream(id: i32, kind: StreamKind, width: u32, height: u32) -> StreamInfo {
        StreamInfo {
            id,
            kind,
            width,
            height,
        }
    }

    /// dv-processing's description of a DAVIS346 recording (abridged).
    const DAVIS: &str = r#"<dv version="2.0">
    <node name="outInfo" path="/mainloop/Recorder/outInfo/">
        <node name="0" path="/mainloop/Recorder/outInfo/0/">
            <attr key="compression" type="string">LZ4</attr>
            <attr key="typeIdentifier" type="string">EVTS</attr>
            <node name="info" path="/mainloop/Recorder/outInfo/0/info/">
                <attr key="sizeX" type="int">346</attr>
                <attr key="sizeY" type="int">260</attr>
                <attr key="tsOffset" type="long">1589163005536052</attr>
            </node>
        </node>
        <node name="1" path="/mainloop/Recorder/outInfo/1/">
            <attr key="typeIdentifier" type="string">FRME</attr>
            <node name="info" path="/mainloop/Recorder/outInfo/1/info/">
                <attr key="sizeX" type="int">346</attr>
                <attr key="sizeY" type="int">260</attr>
            </node>
        </node>
        <node name="2" path="/mainloop/Recorder/outInfo/2/">
            <attr key="typeIdentifier" type="string">IMUS</attr>
            <node name="info" path="/mainloop/Recorder/outInfo/2/info/">
                <attr key="source" type="string">DAVIS346_00000002</attr>
            </node>
        </node>
    </node>
</dv>
"#;

    #[test]
    fn reads_the_streams_of_a_dv_description() {
        assert_eq!(
            parse_description(DAVIS).expect("well-formed"),
            [
                stream(0, StreamKind::Events, 346, 260),
                stream(1, StreamKind::Frames, 346, 260),
                stream(2, StreamKind::Imu, 0, 0),
            ]
        );
    }

    #[test]
    fn the_written_description_reads_back() {
        let kinds = [
            StreamKind::Events,
            StreamKind::Frames,
            StreamKind::Imu,
            StreamKind::Triggers,
            StreamKind::Other("A&B<\"x\">".into()),
        ];
        let g = crate::Geometry {
            width: 640,
            height: 480,
        };
        let streams: Vec<OutputStream> = kinds
            .iter()
            .map(|k| OutputStream::new(k.clone(), "cam", g))
            .collect();
        let xml = description_xml(&streams, Compression::Zstd);
        assert_eq!(
            parse_description(&xml).expect("well-formed"),
            [
                stream(0, StreamKind::Events, 640, 480),
                stream(1, StreamKind::Frames, 640, 480),
                stream(2, StreamKind::Imu, 0, 0),
                stream(3, StreamKind::Triggers, 0, 0),
                stream(4, StreamKind::Other("A&B<\"x\">".into()), 0, 0),
            ]
        );
    }

    #[test]
    fn several_cameras_each_with_its_size_and_source() {
        let (a, b) = (
            crate::Geometry {
                width: 1280,
                height: 720,
            },
            crate::Geometry {
                width: 346,
                height: 260,
            },
        );
        let streams = [
            OutputStream::new(StreamKind::Events, "dvs", a),
            OutputStream::new(StreamKind::Events, "davis", b),
            OutputStream::new(StreamKind::Frames, "davis", b),
            OutputStream::new(StreamKind::Imu, "davis", b),
        ];
        let xml = description_xml(&streams, Compression::Lz4);
        assert_eq!(
            parse_description(&xml).expect("well-formed"),
            [
                stream(0, StreamKind::Events, 1280, 720),
                stream(1, StreamKind::Events, 346, 260),
                stream(2, StreamKind::Frames, 346, 260),
                stream(3, StreamKind::Imu, 0, 0),
            ]
        );
        // As dv-processing's camera writers: the output's name, and the camera in `info`.
        assert!(xml.contains(
            "<node name=\"1\" path=\"/outInfo/1/\">\n            <attr key=\"compression\" type=\"string\">LZ4</attr>"
        ));
        assert_eq!(
            xml.matches("<attr key=\"originalOutputName\" type=\"string\">events</attr>")
                .count(),
            2
        );
        assert_eq!(
            xml.matches("<attr key=\"source\" type=\"string\">davis</attr>")
                .count(),
            3
        );
        assert_eq!(
            xml.matches("<attr key=\"source\" type=\"string\">dvs</attr>")
                .count(),
            1
        );
    }

    #[test]
    fn ignores_what_it_does_not_know() {
        // Self-closing and unknown elements, comments, a declaration, entities, CDATA,
        // attributes outside `outInfo`, a stream without a type and one with a bad size.
        let xml = r#"<?xml version="1.0"?>
<dv version="2.0"><!-- comment -->
  <attr key="typeIdentifier">EVTS</attr>
  <node name="outInfo">
    <attr key="typeIdentifier">EVTS</attr>
    <node name="empty"/>
    <extra><node name="7"><attr key="typeIdentifier"><![CDATA[TRIG]]></attr></node></extra>
    <node name="3">
      <attr key="typeIdentifier" type="string"> E&#86;TS </attr>
      <node name="info">
        <attr key="sizeX" type="int">12</attr>
        <attr key="sizeY" type="int">-1</attr>
        <node name="deeper"><attr key="sizeX">99</attr></node>
      </node>
      <node name="other"><attr key="sizeX">98</attr></node>
    </node>
    <node name="4"><node name="info"><attr key="sizeX">5</attr></node></node>
  </node>
</dv>"#;
        assert_eq!(
            parse_description(xml).expect("well-formed"),
            [
                stream(7, StreamKind::Triggers, 0, 0),
                stream(3, StreamKind::Events, 12, 0),
            ]
        );
        assert_eq!(parse_description("").expect("empty"), []);
        assert_eq!(parse_description("<dv/>").expect("well-formed"), []);
    }

    #[test]
    fn malformed_xml_is_an_error_with_its_position() {
        for (xml, at) in [
            ("<dv><node name=\"outInfo\">", 25),
            ("<dv>\n  <node name=\"outInfo\"></dv>", 28),
            ("<dv>\n <attr key=\"a\" key=\"b\"/></dv>", 20),
            ("<dv>&nope;</dv>", 4),
            ("<dv>\n é<x</dv>", 10),
            ("<!DOCTYPE dv [<!ENTITY a \"b\">]><dv/>", 0),
            ("not xml", 0),
        ] {
            let e = parse_description(xml).expect_err("malformed");
            assert_eq!(e.at, at, "{xml:?}: {}", e.error);
        }
    }

    #[test]
    fn deep_nesting_is_no_stack_overflow() {
        let xml = "<node name=\"outInfo\">".repeat(200_000);
        assert!(parse_description(&xml).is_err());
        let xml = format!(
            "{}{}",
            "<node name=\"x\">".repeat(100_000),
            "</node>".repeat(100_000)
        );
        assert_eq!(parse_description(&xml).expect("well-formed"), []);
    }
}
