//! A small, explicit binary format for env snapshots.
//!
//! Layout: magic `HLSN`, format version, env id, a fingerprint of the env's config, then the
//! env's own fields in the order it writes them. The header lets `restore` refuse bytes taken
//! from another env or another config with a message instead of misreading them.

use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::EnvError;

const MAGIC: &[u8; 4] = b"HLSN";
const FORMAT_VERSION: u16 = 1;

/// FNV-1a, 64-bit: a stable fingerprint of a config's canonical JSON (not for security).
pub(crate) fn fingerprint(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

pub struct SnapshotWriter {
    buf: Vec<u8>,
}

impl SnapshotWriter {
    pub fn new(env_id: &str, config_fingerprint: u64) -> Self {
        let mut w = Self {
            buf: Vec::with_capacity(256),
        };
        w.buf.extend_from_slice(MAGIC);
        w.buf.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        w.str(env_id);
        w.u64(config_fingerprint);
        w
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn bool(&mut self, v: bool) {
        self.u8(v as u8);
    }
    pub fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn str(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.buf.extend_from_slice(s.as_bytes());
    }
    /// The generator's seed, stream and position: enough to continue it exactly.
    pub fn rng(&mut self, rng: &ChaCha8Rng) {
        self.buf.extend_from_slice(&rng.get_seed());
        self.u64(rng.get_stream());
        self.buf
            .extend_from_slice(&rng.get_word_pos().to_le_bytes());
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

pub struct SnapshotReader<'a> {
    bytes: &'a [u8],
}

impl<'a> SnapshotReader<'a> {
    /// Checks the header against the restoring env's id and config fingerprint.
    pub fn new(bytes: &'a [u8], env_id: &str, config_fingerprint: u64) -> Result<Self, EnvError> {
        let mut r = Self { bytes };
        if r.take(4)? != MAGIC {
            return Err(bad("not a hardline snapshot (bad magic)"));
        }
        let version = u16::from_le_bytes(r.array()?);
        if version != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {version}, this build reads {FORMAT_VERSION}"
            )));
        }
        let id = r.str()?;
        if id != env_id {
            return Err(bad(format!(
                "taken from `{id}`, cannot restore into `{env_id}`"
            )));
        }
        if r.u64()? != config_fingerprint {
            return Err(bad("taken from an instance with a different config"));
        }
        Ok(r)
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], EnvError> {
        if self.bytes.len() < n {
            return Err(bad("truncated"));
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Ok(head)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], EnvError> {
        Ok(self.take(N)?.try_into().expect("take returns N bytes"))
    }
    pub fn u8(&mut self) -> Result<u8, EnvError> {
        Ok(self.take(1)?[0])
    }
    pub fn bool(&mut self) -> Result<bool, EnvError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(bad(format!("bad bool byte {v}"))),
        }
    }
    pub fn u32(&mut self) -> Result<u32, EnvError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    pub fn u64(&mut self) -> Result<u64, EnvError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    pub fn f64(&mut self) -> Result<f64, EnvError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    pub fn str(&mut self) -> Result<&'a str, EnvError> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).map_err(|_| bad("string is not UTF-8"))
    }
    pub fn rng(&mut self) -> Result<ChaCha8Rng, EnvError> {
        let mut rng = ChaCha8Rng::from_seed(self.array()?);
        rng.set_stream(self.u64()?);
        rng.set_word_pos(u128::from_le_bytes(self.array()?));
        Ok(rng)
    }
    /// Fails unless every byte was consumed.
    pub fn finish(self) -> Result<(), EnvError> {
        if self.bytes.is_empty() {
            Ok(())
        } else {
            Err(bad(format!("{} trailing bytes", self.bytes.len())))
        }
    }
}

/// The envelope of every restored state value the envs do not bound more tightly (positions,
/// velocities, angles, integrators): `[−1e15, 1e15]`. No episode reaches it in practice (at
/// 1 m/s² a car needs 30 million years to reach 1e15 m/s), and inside it every product of two
/// state values stays finite, so a picture or a step of a restored state is well defined.
pub const STATE_ENVELOPE: std::ops::RangeInclusive<f64> = -1e15..=1e15;

fn bad(message: impl Into<String>) -> EnvError {
    EnvError::InvalidSnapshot(message.into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn rng_round_trips_mid_stream() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..13 {
            rng.random::<u32>();
        }
        let mut w = SnapshotWriter::new("x", 1);
        w.rng(&rng);
        let bytes = w.finish();
        let mut r = SnapshotReader::new(&bytes, "x", 1).unwrap();
        let mut back = r.rng().unwrap();
        r.finish().unwrap();
        let a: Vec<u64> = (0..8).map(|_| rng.random()).collect();
        let b: Vec<u64> = (0..8).map(|_| back.random()).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn header_refuses_other_env_or_config() {
        let bytes = SnapshotWriter::new("act-v0", 42).finish();
        assert!(SnapshotReader::new(&bytes, "act-v0", 42).is_ok());
        assert!(SnapshotReader::new(&bytes, "dvml-v0", 42).is_err());
        assert!(SnapshotReader::new(&bytes, "act-v0", 43).is_err());
        assert!(SnapshotReader::new(&bytes[..5], "act-v0", 42).is_err());
        assert!(SnapshotReader::new(b"garbage-bytes-here", "act-v0", 42).is_err());
    }
}
