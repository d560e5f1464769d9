//! A minimal TensorBoard event-file writer for scalars, text and images.
//!
//! An event file is a TFRecord stream: each record is `u64 length`, `u32 masked
//! crc32c(length)`, the bytes, `u32 masked crc32c(bytes)`. Each record holds an `Event`
//! protobuf (`wall_time = 1`, `step = 2`, `file_version = 3`, `summary = 5`), whose
//! `Summary` holds `Value`s: `{ tag = 1, simple_value = 2 }` for a scalar, `{ tag = 1,
//! image = 4: Image { height = 1, width = 2, colorspace = 3, encoded_image_string = 4 } }`
//! for a PNG, and for text (the text plugin's form) `{ tag = 1, metadata = 9:
//! SummaryMetadata { plugin_data = 1: { plugin_name = 1: "text" } }, tensor = 8:
//! TensorProto { dtype = 1: DT_STRING (7), tensor_shape = 2: {}, string_val = 8 } }`.
//! Encoded by hand: these few messages do not justify a protobuf toolchain in the learner.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

const CASTAGNOLI: u32 = 0x82F6_3B78;

fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ CASTAGNOLI
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn bytes_field(field: u64, data: &[u8], out: &mut Vec<u8>) {
    varint(field << 3 | 2, out);
    varint(data.len() as u64, out);
    out.extend_from_slice(data);
}

fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = Vec::new();
    varint(1 << 3 | 1, &mut e);
    e.extend_from_slice(&wall_time.to_le_bytes());
    varint(2 << 3, &mut e);
    varint(step as u64, &mut e);
    body(&mut e);
    e
}

pub struct EventWriter {
    out: BufWriter<File>,
}

impl EventWriter {
    /// Create `events.out.tfevents.<time>.strata` in `dir`.
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let path = dir.join(format!(
            "events.out.tfevents.{}.{:09}.strata",
            now.as_secs(),
            now.subsec_nanos()
        ));
        let mut w = Self {
            out: BufWriter::new(File::create(path)?),
        };
        w.record(&event(now.as_secs_f64(), 0, |e| {
            bytes_field(3, b"brain.Event:2", e)
        }))?;
        Ok(w)
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }

    /// One event at `step` whose summary holds `values` (each an encoded `Value`).
    fn summary(&mut self, step: i64, values: &[Vec<u8>]) -> std::io::Result<()> {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_secs_f64();
        let mut summary = Vec::new();
        for value in values {
            bytes_field(1, value, &mut summary);
        }
        let e = event(now, step, |e| bytes_field(5, &summary, e));
        self.record(&e)?;
        self.out.flush()
    }

    pub fn scalars(&mut self, step: i64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let values: Vec<Vec<u8>> = values
            .iter()
            .map(|(tag, v)| {
                let mut value = Vec::new();
                bytes_field(1, tag.as_bytes(), &mut value);
                varint(2 << 3 | 5, &mut value);
                value.extend_from_slice(&(*v as f32).to_le_bytes());
                value
            })
            .collect();
        self.summary(step, &values)
    }

    /// `text` under `tag`, as TensorBoard's text tab shows it (markdown).
    pub fn text(&mut self, step: i64, tag: &str, text: &str) -> std::io::Result<()> {
        let mut plugin = Vec::new();
        bytes_field(1, b"text", &mut plugin);
        let mut metadata = Vec::new();
        bytes_field(1, &plugin, &mut metadata);
        let mut tensor = Vec::new();
        varint(1 << 3, &mut tensor);
        varint(7, &mut tensor); // DT_STRING
        bytes_field(2, &[], &mut tensor); // a scalar: no dimensions
        bytes_field(8, text.as_bytes(), &mut tensor);
        let mut value = Vec::new();
        bytes_field(1, tag.as_bytes(), &mut value);
        bytes_field(9, &metadata, &mut value);
        bytes_field(8, &tensor, &mut value);
        self.summary(step, &[value])
    }

    /// The PNG `png` under `tag`, as TensorBoard's images tab shows it. Refused (as
    /// `InvalidData`) unless it is a PNG: its size is read from the header.
    pub fn png(&mut self, step: i64, tag: &str, png: &[u8]) -> std::io::Result<()> {
        let (width, height) = png_size(png).ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidData, "not a PNG image")
        })?;
        let mut image = Vec::new();
        varint(1 << 3, &mut image);
        varint(height.into(), &mut image);
        varint(2 << 3, &mut image);
        varint(width.into(), &mut image);
        varint(3 << 3, &mut image);
        varint(4, &mut image); // RGBA: TensorBoard decodes the PNG itself either way
        bytes_field(4, png, &mut image);
        let mut value = Vec::new();
        bytes_field(1, tag.as_bytes(), &mut value);
        bytes_field(4, &image, &mut value);
        self.summary(step, &[value])
    }
}

/// A PNG's (width, height), from its IHDR chunk.
fn png_size(png: &[u8]) -> Option<(u32, u32)> {
    if png.len() < 24 || &png[..8] != b"\x89PNG\r\n\x1a\n" || &png[12..16] != b"IHDR" {
        return None;
    }
    let be = |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().unwrap_or_default());
    Some((be(16), be(20)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_known_answer() {
        // RFC 3720 test vector: 32 bytes of zeros.
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn records_are_framed_and_checksummed() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(3, &[("train/log_q", 1.5)]).unwrap();
        drop(w);
        let file = std::fs::read_dir(dir.path())
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let bytes = std::fs::read(file).unwrap();
        let mut at = 0;
        let mut records = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()),
                masked_crc(&bytes[at..at + 8])
            );
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(
                u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()),
                masked_crc(data)
            );
            at += 16 + len;
            records += 1;
        }
        assert_eq!(records, 2);
        assert!(bytes.windows(11).any(|w| w == b"train/log_q"));
    }

    #[test]
    fn text_and_images_carry_what_tensorboard_reads() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.text(0, "config", "seed = 1").unwrap();
        // A 3 x 2 PNG's signature and IHDR chunk (the rest is not read).
        let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
        png.extend_from_slice(&3u32.to_be_bytes());
        png.extend_from_slice(&2u32.to_be_bytes());
        png.extend_from_slice(&[8, 6, 0, 0, 0]);
        assert_eq!(png_size(&png), Some((3, 2)));
        w.png(4000, "figures/skills", &png).unwrap();
        let refused = w.png(4000, "figures/bad", b"GIF89a not a png at all.");
        assert_eq!(refused.unwrap_err().kind(), std::io::ErrorKind::InvalidData);
        drop(w);
        let file = std::fs::read_dir(dir.path())
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        let bytes = std::fs::read(file.path()).unwrap();
        let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
        // The text plugin's name, the DT_STRING dtype and the string itself.
        assert!(has(b"\x0a\x06\x0a\x04text"));
        assert!(has(b"\x08\x07\x12\x00\x42\x08seed = 1"));
        // Image { height: 2, width: 3, colorspace: 4, encoded_image_string: the PNG }.
        let mut image = vec![0x08, 2, 0x10, 3, 0x18, 4, 0x22, png.len() as u8];
        image.extend_from_slice(&png);
        assert!(has(&image));
        // Step 4000 (a varint) in the image's event.
        assert!(has(&[0x10, 0xa0, 0x1f]));
        assert!(!has(b"figures/bad"));
    }
}
