//! A protobuf writer: the wire format, field by field, for the two files
//! auditrl writes in protobuf (ONNX models, `crate::onnx`, and TensorBoard
//! events, in the experiments crate). Each needs a dozen fields of a known
//! schema, so a generated crate would be more than the job.

/// One message being written.
#[derive(Debug, Default, Clone)]
pub struct Msg(pub Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire: u8) {
        self.varint(((field as u64) << 3) | wire as u64);
    }
    /// A varint field (int32, int64, uint64, bool, enum).
    pub fn int(mut self, field: u32, v: u64) -> Self {
        self.key(field, 0);
        self.varint(v);
        self
    }
    /// A `double` field.
    pub fn double(mut self, field: u32, v: f64) -> Self {
        self.key(field, 1);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A `float` field.
    pub fn float(mut self, field: u32, v: f32) -> Self {
        self.key(field, 5);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// A `bytes` field.
    pub fn bytes(mut self, field: u32, b: &[u8]) -> Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    /// A `string` field.
    pub fn str(self, field: u32, s: &str) -> Self {
        self.bytes(field, s.as_bytes())
    }
    /// An embedded message.
    pub fn msg(self, field: u32, m: Msg) -> Self {
        self.bytes(field, &m.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_encoded_as_protobuf_does() {
        // Field 1 = 150: the protobuf documentation's example, 08 96 01.
        assert_eq!(Msg::default().int(1, 150).0, vec![0x08, 0x96, 0x01]);
        // Field 2, length-delimited "testing": 12 07 74 65 73 74 69 6e 67.
        assert_eq!(
            Msg::default().str(2, "testing").0,
            [&[0x12, 0x07][..], b"testing"].concat()
        );
        assert_eq!(Msg::default().int(1, u64::MAX).0.len(), 1 + 10);
        assert_eq!(Msg::default().float(3, 1.0).0, vec![0x1d, 0, 0, 0x80, 0x3f]);
        assert_eq!(
            Msg::default().double(1, 1.0).0,
            vec![0x09, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f]
        );
    }
}
