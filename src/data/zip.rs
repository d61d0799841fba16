//! A minimal zip container (PKWARE APPNOTE): stored or deflated members, CRC-32 checked, ZIP64
//! sizes/offsets understood when reading (numpy writes its members with `force_zip64=True`).
//! Writing produces plain (non-ZIP64) archives, enough for files under 4 GiB.

/// CRC-32 (IEEE 802.3, reflected, poly 0xEDB88320).
pub fn crc32(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// The largest member this reader inflates: the directory's size is only a claim, and a hostile
/// archive could otherwise make it allocate without bound.
pub const MAX_MEMBER_BYTES: u64 = 1 << 33;

/// `b[i..i + n]`, or an error if that runs past the end (or `i + n` overflows).
fn bytes_at(b: &[u8], i: usize, n: usize) -> Result<&[u8], String> {
    i.checked_add(n)
        .and_then(|end| b.get(i..end))
        .ok_or_else(|| "truncated zip".to_string())
}

/// `i + n` for offsets read from the archive.
fn add(i: usize, n: usize) -> Result<usize, String> {
    i.checked_add(n)
        .ok_or_else(|| "truncated zip (offset past the end)".to_string())
}

fn u16_at(b: &[u8], i: usize) -> Result<u16, String> {
    bytes_at(b, i, 2)
        .ok()
        .map(|s| u16::from_le_bytes([s[0], s[1]]))
        .ok_or_else(|| "truncated zip".to_string())
}

fn u32_at(b: &[u8], i: usize) -> Result<u32, String> {
    bytes_at(b, i, 4)
        .ok()
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .ok_or_else(|| "truncated zip".to_string())
}

fn u64_at(b: &[u8], i: usize) -> Result<u64, String> {
    bytes_at(b, i, 8)
        .ok()
        .map(|s| u64::from_le_bytes(s.try_into().unwrap()))
        .ok_or_else(|| "truncated zip".to_string())
}

/// Reads all members (name, uncompressed bytes) in central-directory order.
pub fn read_zip(b: &[u8]) -> Result<Vec<(String, Vec<u8>)>, String> {
    if b.len() < 22 {
        return Err(format!(
            "not a zip archive ({} bytes, shorter than an end-of-central-directory record)",
            b.len()
        ));
    }
    // End of central directory: search backwards (comment up to 64 KiB).
    let lo = b.len().saturating_sub(22 + 65535);
    let eocd = (lo..=b.len().saturating_sub(22))
        .rev()
        .find(|&i| b[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or("not a zip archive (no end-of-central-directory record)")?;
    let mut count = u16_at(b, eocd + 10)? as u64;
    let mut cd_off = u32_at(b, eocd + 16)? as u64;
    // ZIP64 end-of-central-directory locator just before the EOCD.
    if eocd >= 20 && b[eocd - 20..eocd - 16] == [0x50, 0x4b, 0x06, 0x07] {
        let z64 = usize::try_from(u64_at(b, eocd - 12)?).map_err(|_| "truncated zip")?;
        if u32_at(b, z64)? != 0x0606_4b50 {
            return Err("bad ZIP64 end-of-central-directory record".into());
        }
        count = u64_at(b, z64 + 32)?;
        cd_off = u64_at(b, z64 + 48)?;
    }
    let mut out = Vec::new();
    let mut total: u64 = 0;
    let mut p = usize::try_from(cd_off).map_err(|_| "truncated zip")?;
    for _ in 0..count {
        if u32_at(b, p)? != 0x0201_4b50 {
            return Err(format!("bad central directory entry at byte {p}"));
        }
        let method = u16_at(b, p + 10)?;
        let crc = u32_at(b, p + 16)?;
        let mut csize = u32_at(b, p + 20)? as u64;
        let mut usize_ = u32_at(b, p + 24)? as u64;
        let nlen = u16_at(b, p + 28)? as usize;
        let xlen = u16_at(b, p + 30)? as usize;
        let clen = u16_at(b, p + 32)? as usize;
        let mut loff = u32_at(b, p + 42)? as u64;
        let name = String::from_utf8_lossy(bytes_at(b, add(p, 46)?, nlen)?).into_owned();
        // ZIP64 extended information: present fields in order usize, csize, offset.
        let mut x = add(p, 46 + nlen)?;
        let xend = add(x, xlen)?;
        while add(x, 4)? <= xend {
            let id = u16_at(b, x)?;
            let sz = u16_at(b, x + 2)? as usize;
            if id == 1 {
                let mut q = x + 4;
                if usize_ == 0xffff_ffff {
                    usize_ = u64_at(b, q)?;
                    q += 8;
                }
                if csize == 0xffff_ffff {
                    csize = u64_at(b, q)?;
                    q += 8;
                }
                if loff == 0xffff_ffff {
                    loff = u64_at(b, q)?;
                }
            }
            x = add(x, 4 + sz)?;
        }
        p = add(xend, clen)?;
        if usize_ > MAX_MEMBER_BYTES {
            return Err(format!(
                "{name}: {usize_} bytes uncompressed, more than the {MAX_MEMBER_BYTES} this reader \
                 accepts (a corrupt directory entry?)"
            ));
        }
        // Members may share one compressed body; bound their sum too.
        total = total.saturating_add(usize_);
        if total > 2 * MAX_MEMBER_BYTES {
            return Err(format!(
                "{name}: the members add up to more than {} bytes uncompressed",
                2 * MAX_MEMBER_BYTES
            ));
        }
        let l = usize::try_from(loff).map_err(|_| format!("{name}: bad local header offset"))?;
        if u32_at(b, l)? != 0x0403_4b50 {
            return Err(format!("{name}: bad local header"));
        }
        let start = add(
            l,
            30 + u16_at(b, add(l, 26)?)? as usize + u16_at(b, add(l, 28)?)? as usize,
        )?;
        let data = usize::try_from(csize)
            .ok()
            .and_then(|c| bytes_at(b, start, c).ok())
            .ok_or_else(|| format!("{name}: truncated member"))?;
        let raw = match method {
            0 => data.to_vec(),
            8 => miniz_oxide::inflate::decompress_to_vec_with_limit(data, usize_ as usize + 1)
                .map_err(|e| format!("{name}: deflate error {:?}", e.status))?,
            m => return Err(format!("{name}: unsupported compression method {m}")),
        };
        if raw.len() as u64 != usize_ {
            return Err(format!(
                "{name}: {} bytes after decompression, directory says {usize_}",
                raw.len()
            ));
        }
        if crc32(&raw) != crc {
            return Err(format!("{name}: CRC mismatch"));
        }
        out.push((name, raw));
    }
    Ok(out)
}

/// Builds a zip archive from (name, bytes) members; deflate level 6 when `compress`.
///
/// # Panics
/// If the archive would exceed 4 GiB (ZIP64 writing is not implemented).
pub fn write_zip(members: &[(String, Vec<u8>)], compress: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    // 1980-01-01 00:00 in DOS format, so archives are byte-identical across runs.
    let (dos_time, dos_date) = (0u16, (1u16 << 5) | 1);
    for (name, data) in members {
        let crc = crc32(data);
        let (method, body) = if compress {
            (8u16, miniz_oxide::deflate::compress_to_vec(data, 6))
        } else {
            (0u16, data.clone())
        };
        assert!(
            out.len() + body.len() < u32::MAX as usize,
            "write_zip: archive larger than 4 GiB"
        );
        let off = out.len() as u32;
        let common = |v: &mut Vec<u8>| {
            v.extend_from_slice(&20u16.to_le_bytes()); // version needed
            v.extend_from_slice(&0u16.to_le_bytes()); // flags
            v.extend_from_slice(&method.to_le_bytes());
            v.extend_from_slice(&dos_time.to_le_bytes());
            v.extend_from_slice(&dos_date.to_le_bytes());
            v.extend_from_slice(&crc.to_le_bytes());
            v.extend_from_slice(&(body.len() as u32).to_le_bytes());
            v.extend_from_slice(&(data.len() as u32).to_le_bytes());
            v.extend_from_slice(&(name.len() as u16).to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes()); // extra length
        };
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        common(&mut out);
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&body);
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // version made by
        common(&mut central);
        central.extend_from_slice(&0u16.to_le_bytes()); // comment length
        central.extend_from_slice(&0u16.to_le_bytes()); // disk number
        central.extend_from_slice(&0u16.to_le_bytes()); // internal attributes
        central.extend_from_slice(&0u32.to_le_bytes()); // external attributes
        central.extend_from_slice(&off.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    let cd_off = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0u8; 4]); // disk numbers
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_off.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_known_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn roundtrip_stored_and_deflated() {
        let m = vec![
            ("a.npy".to_string(), vec![7u8; 1000]),
            ("b.npy".to_string(), b"hello".to_vec()),
        ];
        for c in [false, true] {
            let z = write_zip(&m, c);
            assert_eq!(read_zip(&z).unwrap(), m);
        }
        let mut z = write_zip(&m, false);
        z[40] ^= 1; // corrupt a data byte of the first member
        assert!(read_zip(&z).unwrap_err().contains("CRC"));
        assert!(read_zip(b"nope").is_err());
    }
}
