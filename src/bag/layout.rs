//! Structural check of one MCAP record body before the `mcap` crate parses it.
//!
//! The crate's parser (binrw) reserves every declared string or array length before it reads
//! the bytes, so a 26-byte Header record that declares a 2.2 GB string allocates 2.2 GB. This
//! module walks the record's fields as the MCAP specification lays them out (little endian;
//! strings and byte arrays `u32` length-prefixed, maps and arrays prefixed by their length in
//! bytes) and refuses any length that exceeds the bytes the record really has, so that parsing
//! afterwards allocates at most the record's own size.

/// Why a record body does not fit its declared layout.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed {record} record ({len} bytes): {field} {why}")]
pub struct LayoutError {
    /// Record kind, e.g. "Header".
    pub record: &'static str,
    /// Body length, bytes.
    pub len: usize,
    /// Field that does not fit.
    pub field: &'static str,
    /// What is wrong with it.
    pub why: String,
}

/// A cursor over a record body that checks every read against the bytes left.
struct Fields<'a> {
    record: &'static str,
    body: &'a [u8],
    at: usize,
}

impl<'a> Fields<'a> {
    fn new(record: &'static str, body: &'a [u8]) -> Self {
        Self {
            record,
            body,
            at: 0,
        }
    }

    fn left(&self) -> usize {
        self.body.len() - self.at
    }

    fn error(&self, field: &'static str, why: String) -> LayoutError {
        LayoutError {
            record: self.record,
            len: self.body.len(),
            field,
            why,
        }
    }

    /// Skips `n` fixed bytes.
    fn fixed(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], LayoutError> {
        if n > self.left() {
            return Err(self.error(
                field,
                format!("needs {n} bytes, {} left at byte {}", self.left(), self.at),
            ));
        }
        let s = &self.body[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, LayoutError> {
        let b = self.fixed(field, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, field: &'static str) -> Result<u64, LayoutError> {
        let b = self.fixed(field, 8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    /// A length declared by the file, checked against the bytes left.
    fn declared(&self, field: &'static str, len: u64) -> Result<usize, LayoutError> {
        match usize::try_from(len) {
            Ok(n) if n <= self.left() => Ok(n),
            _ => Err(self.error(
                field,
                format!(
                    "declares {len} bytes, {} left at byte {}",
                    self.left(),
                    self.at
                ),
            )),
        }
    }

    /// A `u32`-prefixed string or byte array.
    fn bytes32(&mut self, field: &'static str) -> Result<&'a [u8], LayoutError> {
        let len = self.u32(field)?;
        let n = self.declared(field, u64::from(len))?;
        self.fixed(field, n)
    }

    /// A `u64`-prefixed byte array.
    fn bytes64(&mut self, field: &'static str) -> Result<&'a [u8], LayoutError> {
        let len = self.u64(field)?;
        let n = self.declared(field, len)?;
        self.fixed(field, n)
    }

    /// A map or array prefixed by its length in bytes, whose entries `entry` checks.
    fn sized(
        &mut self,
        field: &'static str,
        mut entry: impl FnMut(&mut Fields<'a>) -> Result<(), LayoutError>,
    ) -> Result<(), LayoutError> {
        let inner = self.bytes32(field)?;
        let mut f = Fields::new(self.record, inner);
        while f.left() > 0 {
            entry(&mut f)?;
        }
        Ok(())
    }

    fn string_map(&mut self, field: &'static str) -> Result<(), LayoutError> {
        self.sized(field, |f| {
            f.bytes32(field)?;
            f.bytes32(field)?;
            Ok(())
        })
    }

    fn fixed_entries(&mut self, field: &'static str, entry: usize) -> Result<(), LayoutError> {
        self.sized(field, |f| f.fixed(field, entry).map(|_| ()))
    }
}

/// Checks that the body of a record with `opcode` fits the layout of its kind; records of
/// unknown kinds pass (the parser skips them).
///
/// # Errors
/// [`LayoutError`] naming the first field whose declared length or fixed size exceeds the
/// bytes left in the body.
pub fn check_record(opcode: u8, body: &[u8]) -> Result<(), LayoutError> {
    match opcode {
        0x01 => {
            let mut f = Fields::new("Header", body);
            f.bytes32("profile")?;
            f.bytes32("library")?;
        }
        0x02 => {
            Fields::new("Footer", body).fixed("fields", 20)?;
        }
        0x03 => {
            let mut f = Fields::new("Schema", body);
            f.fixed("id", 2)?;
            f.bytes32("name")?;
            f.bytes32("encoding")?;
            f.bytes32("data")?;
        }
        0x04 => {
            let mut f = Fields::new("Channel", body);
            f.fixed("ids", 4)?;
            f.bytes32("topic")?;
            f.bytes32("message_encoding")?;
            f.string_map("metadata")?;
        }
        0x05 => {
            Fields::new("Message", body).fixed("header", 22)?;
        }
        0x06 => {
            let mut f = Fields::new("Chunk", body);
            f.fixed("times, size and crc", 28)?;
            f.bytes32("compression")?;
            f.bytes64("records")?;
        }
        0x07 => {
            let mut f = Fields::new("MessageIndex", body);
            f.fixed("channel_id", 2)?;
            f.fixed_entries("records", 16)?;
        }
        0x08 => {
            let mut f = Fields::new("ChunkIndex", body);
            f.fixed("times and chunk extent", 32)?;
            f.fixed_entries("message_index_offsets", 10)?;
            f.fixed("message_index_length", 8)?;
            f.bytes32("compression")?;
            f.fixed("sizes", 16)?;
        }
        0x09 => {
            let mut f = Fields::new("Attachment", body);
            f.fixed("times", 16)?;
            f.bytes32("name")?;
            f.bytes32("media_type")?;
            f.bytes64("data")?;
            f.fixed("crc", 4)?;
        }
        0x0A => {
            let mut f = Fields::new("AttachmentIndex", body);
            f.fixed("extent, times and size", 40)?;
            f.bytes32("name")?;
            f.bytes32("media_type")?;
        }
        0x0B => {
            let mut f = Fields::new("Statistics", body);
            f.fixed("counts and times", 42)?;
            f.fixed_entries("channel_message_counts", 10)?;
        }
        0x0C => {
            let mut f = Fields::new("Metadata", body);
            f.bytes32("name")?;
            f.string_map("metadata")?;
        }
        0x0D => {
            let mut f = Fields::new("MetadataIndex", body);
            f.fixed("extent", 16)?;
            f.bytes32("name")?;
        }
        0x0E => {
            Fields::new("SummaryOffset", body).fixed("fields", 17)?;
        }
        0x0F => {
            Fields::new("DataEnd", body).fixed("data_section_crc", 4)?;
        }
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn a_well_formed_header_and_channel_pass() {
        let header = [string(b"ros2"), string(b"metapose")].concat();
        assert_eq!(check_record(0x01, &header), Ok(()));
        let mut channel = vec![1, 0, 1, 0];
        channel.extend(string(b"/image"));
        channel.extend(string(b"cdr"));
        let map = [string(b"k"), string(b"v")].concat();
        channel.extend(string(&map));
        assert_eq!(check_record(0x04, &channel), Ok(()));
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused() {
        // The fuzz finding: a 26-byte Header, empty profile, library declaring 0x87000000 bytes.
        let mut body = 0u32.to_le_bytes().to_vec();
        body.extend(0x8700_0000u32.to_le_bytes());
        body.resize(26, 0x3d);
        let e = check_record(0x01, &body).unwrap_err();
        assert_eq!(e.record, "Header");
        assert_eq!(e.field, "library");
        assert!(e.why.contains("2264924160"), "{e}");
    }

    #[test]
    fn map_entries_must_fit_the_map() {
        let mut body = string(b"meta");
        // A map of 8 bytes whose key declares 100 bytes.
        let mut map = 100u32.to_le_bytes().to_vec();
        map.extend_from_slice(&[0; 4]);
        body.extend(string(&map));
        let e = check_record(0x0C, &body).unwrap_err();
        assert_eq!((e.record, e.field), ("Metadata", "metadata"));
    }

    #[test]
    fn short_fixed_records_and_attachments_are_refused() {
        assert!(check_record(0x05, &[0; 21]).is_err());
        assert!(check_record(0x05, &[0; 22]).is_ok());
        // An attachment without room for its CRC (the crate slices out of bounds on it).
        let mut a = vec![0u8; 16];
        a.extend(string(b"n"));
        a.extend(string(b"t"));
        a.extend(0u64.to_le_bytes());
        assert!(check_record(0x09, &a).is_err());
        a.extend([0; 4]);
        assert!(check_record(0x09, &a).is_ok());
        assert!(check_record(0x7f, &[]).is_ok());
    }
}
