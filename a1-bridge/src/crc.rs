//! The CRC32 variant of the A1 SDK (PROTOCOL.md §2.4).
//!
//! CRC-32 with polynomial 0x04C11DB7, MSB first, initial value 0xFFFFFFFF, no final XOR, fed with
//! 32-bit little-endian words from bit 31 down to bit 0. Equivalently CRC-32/MPEG-2 over the byte
//! stream with every 4-byte group reversed.

const POLY: u32 = 0x04C1_1DB7;

/// Byte-wise table for the MSB-first register.
const TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut reg = (i as u32) << 24;
        let mut bit = 0;
        while bit < 8 {
            reg = if reg & 0x8000_0000 != 0 {
                (reg << 1) ^ POLY
            } else {
                reg << 1
            };
            bit += 1;
        }
        table[i] = reg;
        i += 1;
    }
    table
};

/// Slicing-by-4 tables: `SLICE[k][i]` is the register after byte `i` followed by `k` zero bytes.
const SLICE: [[u32; 256]; 4] = {
    let mut t = [[0u32; 256]; 4];
    t[0] = TABLE;
    let mut k = 1;
    while k < 4 {
        let mut i = 0;
        while i < 256 {
            let prev = t[k - 1][i];
            t[k][i] = (prev << 8) ^ TABLE[(prev >> 24) as usize];
            i += 1;
        }
        k += 1;
    }
    t
};

#[inline]
fn feed_byte(reg: u32, byte: u8) -> u32 {
    (reg << 8) ^ TABLE[((reg >> 24) as u8 ^ byte) as usize]
}

/// CRC-32/MPEG-2 of a byte stream (check value 0x0376E6E7 for "123456789").
pub fn crc32_mpeg2(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0xFFFF_FFFF, |reg, &b| feed_byte(reg, b))
}

/// The SDK's `crc32(words, n)`: CRC over `words.len() / 4` little-endian words.
///
/// A trailing partial word is ignored, as the SDK only ever passes whole words.
pub fn crc32_words(words: &[u8]) -> u32 {
    let mut reg: u32 = 0xFFFF_FFFF;
    for w in words.chunks_exact(4) {
        // The word is fed MSB first, so it lines up with the register as a whole.
        reg ^= u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
        reg = SLICE[3][(reg >> 24) as usize]
            ^ SLICE[2][((reg >> 16) & 0xFF) as usize]
            ^ SLICE[1][((reg >> 8) & 0xFF) as usize]
            ^ SLICE[0][(reg & 0xFF) as usize];
    }
    reg
}

/// Number of bytes the SDK covers for a datagram of `len` bytes: ⌊len/4⌋ − 1 whole words.
pub const fn covered_len(len: usize) -> usize {
    (len / 4).saturating_sub(1) * 4
}

/// CRC of a whole datagram as the SDK computes it (the CRC field itself sits at `len - 4`).
pub fn packet_crc(packet: &[u8]) -> u32 {
    crc32_words(&packet[..covered_len(packet.len())])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent bit-by-bit form of the SDK routine.
    fn crc32_words_bitwise(words: &[u8]) -> u32 {
        let mut reg: u32 = 0xFFFF_FFFF;
        for w in words.chunks_exact(4) {
            let word = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
            for bit in (0..32).rev() {
                let data = (word >> bit) & 1;
                let top = reg >> 31;
                reg <<= 1;
                if top ^ data == 1 {
                    reg ^= POLY;
                }
            }
        }
        reg
    }

    #[test]
    fn known_inputs_match_protocol_table() {
        assert_eq!(crc32_words(&[]), 0xFFFF_FFFF);
        assert_eq!(crc32_words(&[0, 0, 0, 0]), 0xC704_DD7B);
        assert_eq!(crc32_words(&[1, 2, 3, 4]), 0x1DAB_E74F);
        assert_eq!(crc32_words(&0x1234_5678u32.to_le_bytes()), 0xDF8A_8A2B);
        let mut cmd = [0u8; 610];
        cmd[0] = 0xFF;
        assert_eq!(packet_crc(&cmd), 0xA481_9405);
        let mut state = [0u8; 771];
        state[0] = 0xFF;
        assert_eq!(packet_crc(&state), 0xC690_14BF);
    }

    #[test]
    fn mpeg2_check_value() {
        assert_eq!(crc32_mpeg2(b"123456789"), 0x0376_E6E7);
    }

    #[test]
    fn table_form_equals_bitwise_form() {
        let mut x: u32 = 0x9E37_79B9;
        let mut buf = [0u8; 256];
        for len in (0..256).step_by(4) {
            for b in buf.iter_mut() {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                *b = x as u8;
            }
            assert_eq!(crc32_words(&buf[..len]), crc32_words_bitwise(&buf[..len]));
        }
    }

    #[test]
    fn word_crc_is_mpeg2_of_swapped_bytes() {
        let data: Vec<u8> = (0u8..64).map(|i| i.wrapping_mul(37)).collect();
        let swapped: Vec<u8> = data
            .chunks_exact(4)
            .flat_map(|w| [w[3], w[2], w[1], w[0]])
            .collect();
        assert_eq!(crc32_words(&data), crc32_mpeg2(&swapped));
    }

    #[test]
    fn coverage_leaves_a1_gaps() {
        assert_eq!(covered_len(610), 604);
        assert_eq!(covered_len(771), 764);
        assert_eq!(covered_len(113), 108);
        assert_eq!(covered_len(1025), 1020);
    }
}
