//! A short stable digest for telling results, checkpoints and sets apart.

/// FNV-1a, 64 bits: a short stable digest of bytes that tells apart
/// results made from different inputs (not a defence against forgery).
#[derive(Debug, Clone, Copy)]
pub struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    pub fn update(mut self, bytes: &[u8]) -> Self {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
        self
    }

    pub fn value(self) -> u64 {
        self.0
    }

    /// The digest as 16 hex digits.
    pub fn hex(self) -> String {
        format!("{:016x}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::Fnv1a;

    #[test]
    fn it_is_fnv1a_64() {
        // The published test vectors of FNV-1a, 64 bits.
        assert_eq!(Fnv1a::default().hex(), "cbf29ce484222325");
        assert_eq!(Fnv1a::default().update(b"a").hex(), "af63dc4c8601ec8c");
        assert_eq!(
            Fnv1a::default().update(b"foo").value(),
            Fnv1a::default().update(b"f").update(b"oo").value()
        );
        assert_eq!(Fnv1a::default().update(b"foobar").hex(), "85944171f73967e8");
    }
}
