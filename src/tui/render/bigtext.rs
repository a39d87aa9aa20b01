//! Three-row digits for the rest countdown and the live angle.

const GLYPHS: [(char, [&str; 3]); 14] = [
    ('0', ["█▀█", "█ █", "▀▀▀"]),
    ('1', [" ▀█", "  █", "  ▀"]),
    ('2', ["▀▀█", "█▀▀", "▀▀▀"]),
    ('3', ["▀▀█", " ▀█", "▀▀▀"]),
    ('4', ["█ █", "▀▀█", "  ▀"]),
    ('5', ["█▀▀", "▀▀█", "▀▀▀"]),
    ('6', ["█▀▀", "█▀█", "▀▀▀"]),
    ('7', ["▀▀█", "  █", "  ▀"]),
    ('8', ["█▀█", "█▀█", "▀▀▀"]),
    ('9', ["█▀█", "▀▀█", "▀▀▀"]),
    ('-', ["   ", "▀▀▀", "   "]),
    ('.', ["   ", "   ", " ▀ "]),
    (' ', ["   ", "   ", "   "]),
    ('°', ["▄▀▄", " ▀ ", "   "]),
];

/// The three rows of `s` in big digits (unknown characters become blanks).
pub fn big(s: &str) -> [String; 3] {
    let mut rows = [String::new(), String::new(), String::new()];
    for (i, c) in s.chars().enumerate() {
        let g = GLYPHS
            .iter()
            .find(|(k, _)| *k == c)
            .map(|(_, g)| g)
            .unwrap_or(&GLYPHS[12].1);
        for (r, row) in rows.iter_mut().enumerate() {
            if i > 0 {
                row.push(' ');
            }
            row.push_str(g[r]);
        }
    }
    rows
}
