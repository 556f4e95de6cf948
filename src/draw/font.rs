//! A 5×7 bitmap font: every printable ASCII character and the few others ria's figures
//! write (arrows, check marks, ×, ·, …, ≤ ≥ ±, some Greek), drawn at any integer scale,
//! with measuring and word wrapping so that no title runs off its figure.

use super::canvas::Canvas;

/// Width of one character cell (5 pixels and a gap) and height of a line, at scale 1.
pub const ADVANCE: usize = 6;
pub const LINE_HEIGHT: usize = 9;

/// The 5×7 bitmap of `c`, one row per byte (the low 5 bits, most significant on the
/// left), or `None` when the font has no glyph for it. (A table, one line a glyph: the
/// function is long because the font is.)
pub fn glyph(c: char) -> Option<[u8; 7]> {
    Some(match c {
        'a' => [0, 0, 14, 1, 15, 17, 15],
        'b' => [16, 16, 22, 25, 17, 17, 30],
        'c' => [0, 0, 14, 16, 16, 17, 14],
        'd' => [1, 1, 13, 19, 17, 17, 15],
        'e' => [0, 0, 14, 17, 31, 16, 14],
        'f' => [6, 9, 8, 28, 8, 8, 8],
        'g' => [0, 15, 17, 17, 15, 1, 14],
        'h' => [16, 16, 22, 25, 17, 17, 17],
        'i' => [4, 0, 12, 4, 4, 4, 14],
        'j' => [2, 0, 6, 2, 2, 18, 12],
        'k' => [16, 16, 18, 20, 24, 20, 18],
        'l' => [12, 4, 4, 4, 4, 4, 14],
        'm' => [0, 0, 26, 21, 21, 17, 17],
        'n' => [0, 0, 22, 25, 17, 17, 17],
        'o' => [0, 0, 14, 17, 17, 17, 14],
        'p' => [0, 0, 30, 17, 30, 16, 16],
        'q' => [0, 0, 13, 19, 15, 1, 1],
        'r' => [0, 0, 22, 25, 16, 16, 16],
        's' => [0, 0, 15, 16, 14, 1, 30],
        't' => [8, 8, 28, 8, 8, 9, 6],
        'u' => [0, 0, 17, 17, 17, 19, 13],
        'v' => [0, 0, 17, 17, 17, 10, 4],
        'w' => [0, 0, 17, 17, 21, 21, 10],
        'x' => [0, 0, 17, 10, 4, 10, 17],
        'y' => [0, 0, 17, 17, 15, 1, 14],
        'z' => [0, 0, 31, 2, 4, 8, 31],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [30, 1, 1, 14, 1, 1, 30],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        ';' => [0, 12, 12, 0, 12, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '-' | '−' | '–' | '—' => [0, 0, 0, 31, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '/' => [1, 2, 2, 4, 8, 8, 16],
        '\\' => [16, 8, 8, 4, 2, 2, 1],
        '%' => [25, 26, 2, 4, 8, 11, 19],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '[' => [14, 8, 8, 8, 8, 8, 14],
        ']' => [14, 2, 2, 2, 2, 2, 14],
        '{' => [2, 4, 4, 8, 4, 4, 2],
        '}' => [8, 4, 4, 2, 4, 4, 8],
        '<' => [2, 4, 8, 16, 8, 4, 2],
        '>' => [8, 4, 2, 1, 2, 4, 8],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '*' => [0, 4, 21, 14, 21, 4, 0],
        '?' => [14, 17, 1, 2, 4, 0, 4],
        '!' => [4, 4, 4, 4, 4, 0, 4],
        '\'' | '’' | '‘' => [4, 4, 8, 0, 0, 0, 0],
        '"' | '“' | '”' => [10, 10, 20, 0, 0, 0, 0],
        '`' => [8, 4, 2, 0, 0, 0, 0],
        '#' => [10, 10, 31, 10, 31, 10, 10],
        '$' => [4, 15, 20, 14, 5, 30, 4],
        '&' => [12, 18, 20, 8, 21, 18, 13],
        '@' => [14, 17, 1, 13, 21, 21, 14],
        '^' => [4, 10, 17, 0, 0, 0, 0],
        '|' => [4, 4, 4, 4, 4, 4, 4],
        '~' => [0, 0, 8, 21, 2, 0, 0],
        '→' => [0, 4, 2, 31, 2, 4, 0],
        '←' => [0, 4, 8, 31, 8, 4, 0],
        '✓' => [0, 1, 2, 2, 20, 8, 0],
        '✗' | '×' => [0, 17, 10, 4, 10, 17, 0],
        '·' => [0, 0, 0, 12, 12, 0, 0],
        '…' => [0, 0, 0, 0, 0, 0, 21],
        '≤' => [2, 4, 8, 4, 2, 0, 14],
        '≥' => [8, 4, 2, 4, 8, 0, 14],
        '±' => [4, 4, 31, 4, 4, 0, 31],
        'α' => [0, 0, 13, 18, 18, 18, 13],
        'β' => [14, 17, 30, 17, 17, 30, 16],
        'λ' => [8, 4, 4, 10, 10, 17, 17],
        'θ' => [14, 17, 17, 31, 17, 17, 14],
        'ε' => [0, 0, 15, 16, 14, 16, 15],
        'Σ' => [31, 16, 8, 4, 8, 16, 31],
        '√' => [3, 2, 2, 2, 18, 10, 4],
        _ => return None,
    })
}

/// Characters of `s` the font cannot draw (a test holds every figure's text to none).
pub fn missing_glyphs(s: &str) -> Vec<char> {
    s.chars().filter(|&c| glyph(c).is_none()).collect()
}

/// The width in pixels of `s` at `scale`.
pub fn text_width(s: &str, scale: usize) -> usize {
    s.chars().count() * ADVANCE * scale
}

/// Draws `s` with its top-left corner at (x, y), each font pixel a scale × scale block.
/// A character without a glyph is drawn as '?' (none of ria's own texts has one).
pub fn text(canvas: &mut Canvas, x: f32, y: f32, s: &str, color: [f32; 3], scale: usize) {
    let k = scale.max(1) as f32;
    for (i, c) in s.chars().enumerate() {
        let g = glyph(c).or_else(|| glyph('?')).expect("the font has '?'");
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 1 {
                    let (px, py) = (x + (i * ADVANCE + col) as f32 * k, y + row as f32 * k);
                    canvas.rect(px, py, px + k, py + k, color, 1.0);
                }
            }
        }
    }
}

/// `s` broken at spaces into lines of at most `max_width` pixels at `scale` (a word
/// longer than a line is cut).
pub fn wrap(s: &str, max_width: usize, scale: usize) -> Vec<String> {
    let max_chars = (max_width / (ADVANCE * scale.max(1))).max(1);
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in s.split(' ') {
        let mut word: Vec<char> = word.chars().collect();
        while word.len() > max_chars {
            if !line.is_empty() {
                lines.push(std::mem::take(&mut line));
            }
            lines.push(word.drain(..max_chars).collect());
        }
        let word: String = word.into_iter().collect();
        let needed = line.chars().count() + usize::from(!line.is_empty()) + word.chars().count();
        if needed > max_chars && !line.is_empty() {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(&word);
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    lines
}

/// Draws `s` wrapped to `max_width`; returns the height used.
pub fn paragraph(
    canvas: &mut Canvas,
    x: f32,
    y: f32,
    s: &str,
    max_width: usize,
    color: [f32; 3],
    scale: usize,
) -> usize {
    let lines = wrap(s, max_width, scale);
    for (k, line) in lines.iter().enumerate() {
        text(canvas, x, y + (k * LINE_HEIGHT * scale) as f32, line, color, scale);
    }
    lines.len() * LINE_HEIGHT * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printable_ascii_character_has_a_glyph() {
        let ascii: String = (32u8..127).map(char::from).collect();
        assert_eq!(missing_glyphs(&ascii), Vec::<char>::new());
        assert_eq!(missing_glyphs("→ ✓ ✗ × · … ≤ ≥ ± α β λ Σ"), Vec::<char>::new());
    }

    #[test]
    fn wrapped_lines_fit_their_width() {
        let s = "obstacles on the left lane ; solid line on the right | cannot turn left, cannot turn right";
        for width in [60, 100, 200, 1000] {
            let lines = wrap(s, width, 1);
            assert!(lines.iter().all(|l| text_width(l, 1) <= width.max(ADVANCE)), "{width}: {lines:?}");
            assert_eq!(
                lines.join(" ").split_whitespace().collect::<String>(),
                s.split_whitespace().collect::<String>()
            );
        }
        assert_eq!(wrap("abcdefghij", 24, 1), vec!["abcd", "efgh", "ij"], "a long word is cut");
    }
}
