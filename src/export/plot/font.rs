//! A small bitmap font for plot text: 5 columns × 7 rows above the baseline plus 2 descender
//! rows, ASCII 32–126 and a few symbols that reports use (± δ × · − → ≤ ≥ µ ° ² … σ Δ).
//!
//! Glyphs are written as rows of `#` (ink) and `.` separated by spaces, 7 to 9 rows, parsed at
//! compile time (a malformed row fails the build). Text is set proportionally: each glyph advances
//! by its inked width plus one column, so "0.955" does not look spaced out; a space advances by
//! four columns. Characters without a glyph are drawn as a hollow box, never skipped.

/// Rows above the baseline (the cap height).
pub const CAP_ROWS: i64 = 7;
/// All rows including descenders.
pub const ROWS: i64 = 9;

/// One parsed glyph: row bit masks (bit 4 = leftmost column), inked column range.
#[derive(Clone, Copy, Debug)]
pub struct Glyph {
    pub rows: [u8; 9],
    /// First inked column (0–4); 0 for a blank glyph.
    pub left: u8,
    /// Advance in font columns, including the one-column gap.
    pub advance: u8,
}

impl Glyph {
    /// Whether the pixel at column `c` (0–4), row `r` (0–8) is inked.
    pub fn ink(&self, c: usize, r: usize) -> bool {
        r < 9 && c < 5 && self.rows[r] & (0x10 >> c) != 0
    }
}

const fn parse(s: &str) -> Glyph {
    let b = s.as_bytes();
    let mut rows = [0u8; 9];
    let (mut r, mut c, mut i) = (0usize, 0usize, 0usize);
    while i < b.len() {
        match b[i] {
            b' ' => {
                assert!(c == 5, "font: a glyph row is not 5 columns wide");
                r += 1;
                c = 0;
            }
            b'#' => {
                rows[r] |= 0x10 >> c;
                c += 1;
            }
            b'.' => c += 1,
            _ => panic!("font: glyph rows use only '#', '.' and spaces"),
        }
        assert!(c <= 5 && r < 9, "font: glyph too large");
        i += 1;
    }
    assert!(
        c == 5 && r >= 6,
        "font: a glyph has 7 to 9 rows of 5 columns"
    );
    let mut mask = 0u8;
    let mut k = 0;
    while k < 9 {
        mask |= rows[k];
        k += 1;
    }
    if mask == 0 {
        return Glyph {
            rows,
            left: 0,
            advance: 4,
        };
    }
    let mut left = 0u8;
    while mask & (0x10 >> left) == 0 {
        left += 1;
    }
    let mut right = 4u8;
    while mask & (0x10 >> right) == 0 {
        right -= 1;
    }
    Glyph {
        rows,
        left,
        advance: right - left + 2,
    }
}

/// ASCII 32 ('␠') to 126 ('~'), in order.
pub const ASCII: [Glyph; 95] = [
    parse("..... ..... ..... ..... ..... ..... ....."), // space
    parse("..#.. ..#.. ..#.. ..#.. ..#.. ..... ..#.."), // !
    parse(".#.#. .#.#. ..... ..... ..... ..... ....."), // "
    parse(".#.#. .#.#. ##### .#.#. ##### .#.#. .#.#."), // #
    parse("..#.. .#### #.#.. .###. ..#.# ####. ..#.."), // $
    parse("##... ##..# ...#. ..#.. .#... #..## ...##"), // %
    parse(".##.. #..#. #.#.. .#... #.#.# #..#. .##.#"), // &
    parse("..#.. ..#.. ..... ..... ..... ..... ....."), // '
    parse("...#. ..#.. .#... .#... .#... ..#.. ...#."), // (
    parse(".#... ..#.. ...#. ...#. ...#. ..#.. .#..."), // )
    parse("..... ..#.. #.#.# .###. #.#.# ..#.. ....."), // *
    parse("..... ..#.. ..#.. ##### ..#.. ..#.. ....."), // +
    parse("..... ..... ..... ..... ..... ..... ..#.. ..#.. .#..."), // ,
    parse("..... ..... ..... .###. ..... ..... ....."), // -
    parse("..... ..... ..... ..... ..... ..... ..#.."), // .
    parse("....# ...#. ...#. ..#.. .#... .#... #...."), // /
    parse(".###. #...# #..## #.#.# ##..# #...# .###."), // 0
    parse("..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###."), // 1
    parse(".###. #...# ....# ...#. ..#.. .#... #####"), // 2
    parse(".###. #...# ....# ..##. ....# #...# .###."), // 3
    parse("...#. ..##. .#.#. #..#. ##### ...#. ...#."), // 4
    parse("##### #.... ####. ....# ....# #...# .###."), // 5
    parse("..##. .#... #.... ####. #...# #...# .###."), // 6
    parse("##### ....# ...#. ..#.. .#... .#... .#..."), // 7
    parse(".###. #...# #...# .###. #...# #...# .###."), // 8
    parse(".###. #...# #...# .#### ....# ...#. .##.."), // 9
    parse("..... ..... ..#.. ..... ..... ..#.. ....."), // :
    parse("..... ..... ..#.. ..... ..... ..#.. ..#.. .#..."), // ;
    parse("...#. ..#.. .#... #.... .#... ..#.. ...#."), // <
    parse("..... ..... ##### ..... ##### ..... ....."), // =
    parse(".#... ..#.. ...#. ....# ...#. ..#.. .#..."), // >
    parse(".###. #...# ....# ...#. ..#.. ..... ..#.."), // ?
    parse(".###. #...# #.### #.#.# #.### #.... .####"), // @
    parse(".###. #...# #...# ##### #...# #...# #...#"), // A
    parse("####. #...# #...# ####. #...# #...# ####."), // B
    parse(".###. #...# #.... #.... #.... #...# .###."), // C
    parse("####. #...# #...# #...# #...# #...# ####."), // D
    parse("##### #.... #.... ####. #.... #.... #####"), // E
    parse("##### #.... #.... ####. #.... #.... #...."), // F
    parse(".###. #...# #.... #.### #...# #...# .####"), // G
    parse("#...# #...# #...# ##### #...# #...# #...#"), // H
    parse(".###. ..#.. ..#.. ..#.. ..#.. ..#.. .###."), // I
    parse("..### ...#. ...#. ...#. ...#. #..#. .##.."), // J
    parse("#...# #..#. #.#.. ##... #.#.. #..#. #...#"), // K
    parse("#.... #.... #.... #.... #.... #.... #####"), // L
    parse("#...# ##.## #.#.# #.#.# #...# #...# #...#"), // M
    parse("#...# #...# ##..# #.#.# #..## #...# #...#"), // N
    parse(".###. #...# #...# #...# #...# #...# .###."), // O
    parse("####. #...# #...# ####. #.... #.... #...."), // P
    parse(".###. #...# #...# #...# #.#.# #..#. .##.#"), // Q
    parse("####. #...# #...# ####. #.#.. #..#. #...#"), // R
    parse(".#### #.... #.... .###. ....# ....# ####."), // S
    parse("##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#.."), // T
    parse("#...# #...# #...# #...# #...# #...# .###."), // U
    parse("#...# #...# #...# #...# #...# .#.#. ..#.."), // V
    parse("#...# #...# #...# #.#.# #.#.# #.#.# .#.#."), // W
    parse("#...# #...# .#.#. ..#.. .#.#. #...# #...#"), // X
    parse("#...# #...# .#.#. ..#.. ..#.. ..#.. ..#.."), // Y
    parse("##### ....# ...#. ..#.. .#... #.... #####"), // Z
    parse(".###. .#... .#... .#... .#... .#... .###."), // [
    parse("#.... .#... .#... ..#.. ...#. ...#. ....#"), // backslash
    parse(".###. ...#. ...#. ...#. ...#. ...#. .###."), // ]
    parse("..#.. .#.#. #...# ..... ..... ..... ....."), // ^
    parse("..... ..... ..... ..... ..... ..... ..... #####"), // _
    parse(".#... ..#.. ..... ..... ..... ..... ....."), // `
    parse("..... ..... .###. ....# .#### #...# .####"), // a
    parse("#.... #.... #.##. ##..# #...# #...# ####."), // b
    parse("..... ..... .###. #.... #.... #...# .###."), // c
    parse("....# ....# .##.# #..## #...# #...# .####"), // d
    parse("..... ..... .###. #...# ##### #.... .###."), // e
    parse("..##. .#..# .#... ###.. .#... .#... .#..."), // f
    parse("..... ..... .#### #...# #...# .#### ....# #...# .###."), // g
    parse("#.... #.... #.##. ##..# #...# #...# #...#"), // h
    parse("..#.. ..... .##.. ..#.. ..#.. ..#.. .###."), // i
    parse("...#. ..... ..##. ...#. ...#. ...#. ...#. #..#. .##.."), // j
    parse("#.... #.... #..#. #.#.. ##... #.#.. #..#."), // k
    parse(".##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###."), // l
    parse("..... ..... ##.#. #.#.# #.#.# #.#.# #.#.#"), // m
    parse("..... ..... #.##. ##..# #...# #...# #...#"), // n
    parse("..... ..... .###. #...# #...# #...# .###."), // o
    parse("..... ..... ####. #...# #...# ####. #.... #.... #...."), // p
    parse("..... ..... .#### #...# #...# .#### ....# ....# ....#"), // q
    parse("..... ..... #.##. ##..# #.... #.... #...."), // r
    parse("..... ..... .###. #.... .###. ....# ####."), // s
    parse(".#... .#... ###.. .#... .#... .#..# ..##."), // t
    parse("..... ..... #...# #...# #...# #..## .##.#"), // u
    parse("..... ..... #...# #...# #...# .#.#. ..#.."), // v
    parse("..... ..... #...# #...# #.#.# #.#.# .#.#."), // w
    parse("..... ..... #...# .#.#. ..#.. .#.#. #...#"), // x
    parse("..... ..... #...# #...# #...# .#### ....# #...# .###."), // y
    parse("..... ..... ##### ...#. ..#.. .#... #####"), // z
    parse("...#. ..#.. ..#.. .#... ..#.. ..#.. ...#."), // {
    parse("..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#.. ..#.."), // |
    parse(".#... ..#.. ..#.. ...#. ..#.. ..#.. .#..."), // }
    parse("..... ..... .#... #.#.# ...#. ..... ....."), // ~
];

/// Symbols beyond ASCII.
pub const EXTRA: [(char, Glyph); 16] = [
    ('±', parse("..#.. ..#.. ##### ..#.. ..#.. ..... #####")),
    ('δ', parse(".###. .#... ..#.. .###. #...# #...# .###.")),
    ('×', parse("..... #...# .#.#. ..#.. .#.#. #...# .....")),
    ('·', parse("..... ..... ..... ..#.. ..... ..... .....")),
    ('−', parse("..... ..... ..... ##### ..... ..... .....")),
    ('→', parse("..... ..#.. ...#. ##### ...#. ..#.. .....")),
    ('≤', parse("...#. ..#.. .#... ..#.. ...#. ..... #####")),
    ('≥', parse(".#... ..#.. ...#. ..#.. .#... ..... #####")),
    (
        'µ',
        parse("..... ..... #...# #...# #...# ##..# #.##. #.... #...."),
    ),
    (
        'μ',
        parse("..... ..... #...# #...# #...# ##..# #.##. #.... #...."),
    ),
    ('°', parse(".##.. #..#. .##.. ..... ..... ..... .....")),
    ('²', parse(".##.. ...#. ..#.. .###. ..... ..... .....")),
    ('…', parse("..... ..... ..... ..... ..... ..... #.#.#")),
    ('σ', parse("..... ..... .#### #..#. #...# #...# .###.")),
    ('Δ', parse("..#.. ..#.. .#.#. .#.#. #...# #...# #####")),
    ('λ', parse("#.... .#... .#... ..#.. .#.#. #...# #...#")),
];

const MISSING: Glyph = parse("##### #...# #...# #...# #...# #...# #####");

/// The glyph of `c` (a hollow box when the font has none).
pub fn glyph(c: char) -> &'static Glyph {
    let u = c as u32;
    if (32..127).contains(&u) {
        return &ASCII[(u - 32) as usize];
    }
    EXTRA
        .iter()
        .find(|(e, _)| *e == c)
        .map(|(_, g)| g)
        .unwrap_or(&MISSING)
}

/// Width in pixels of `s` set at integer `scale` (no trailing gap).
pub fn text_width(s: &str, scale: i64) -> i64 {
    let cols: i64 = s.chars().map(|c| glyph(c).advance as i64).sum();
    (cols - 1).max(0) * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_table_is_complete_and_in_order() {
        // Spot-check order by shape: digits are 5 wide except '1', letters inked, space blank.
        assert_eq!(glyph(' ').rows, [0; 9]);
        for c in (33u8..127).map(char::from) {
            assert!(glyph(c).rows.iter().any(|&r| r != 0), "{c:?} has no ink");
        }
        assert!(glyph('0').ink(0, 1) && !glyph('0').ink(0, 0));
        assert!(glyph('A').ink(0, 6) && glyph('A').ink(4, 6) && !glyph('A').ink(2, 6));
        assert!(glyph('g').ink(1, 8), "descender of g");
        assert!(glyph('_').ink(0, 7));
        assert!(glyph('.').ink(2, 6) && glyph('.').advance == 2);
        assert_eq!(glyph('W').advance, 6);
        // Unknown characters get the box, not nothing.
        assert!(glyph('€').ink(0, 0) && glyph('€').ink(4, 6));
        assert!(glyph('±').ink(2, 0));
    }

    #[test]
    fn widths_are_proportional() {
        assert_eq!(text_width("", 2), 0);
        assert_eq!(text_width("0", 1), 5);
        assert_eq!(text_width("00", 1), 11);
        assert!(text_width("1.1", 1) < text_width("000", 1));
        assert_eq!(text_width("00", 3), 33);
    }
}
