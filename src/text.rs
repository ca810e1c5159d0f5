//! Quoting user input in messages: a value that comes back in an error is cut to a length a
//! terminal and a log line can hold, so a 50 MB string does not become a 50 MB error.

/// Longest excerpt of an input quoted in a message [characters].
pub const EXCERPT_CHARS: usize = 80;

/// `text` as a message quotes it: whole if short, else its first [`EXCERPT_CHARS`]
/// characters and how long it was.
pub fn excerpt(text: &str) -> String {
    let mut chars = text.char_indices();
    match chars.nth(EXCERPT_CHARS) {
        None => text.to_owned(),
        Some((cut, _)) => format!("{}... ({} characters)", &text[..cut], text.chars().count()),
    }
}

/// Longest message built around user input [characters].
pub const MESSAGE_CHARS: usize = 400;

/// A message that may quote user input (a parser's, a library's): each quoted part (between
/// `"` or backticks) cut to an [`excerpt`], and the whole to [`MESSAGE_CHARS`].
pub fn bounded_message(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(MESSAGE_CHARS + 40));
    let mut rest = message;
    while let Some(open) = rest.find(['"', '`']) {
        let quote = rest[open..].chars().next().unwrap_or('"');
        out.push_str(&rest[..=open]);
        let inside = &rest[open + 1..];
        let Some(close) = inside.find(quote) else {
            rest = inside;
            out.push_str(&excerpt(rest));
            rest = "";
            break;
        };
        out.push_str(&excerpt(&inside[..close]));
        out.push(quote);
        rest = &inside[close + 1..];
    }
    out.push_str(rest);
    match out.char_indices().nth(MESSAGE_CHARS) {
        None => out,
        Some((cut, _)) => format!("{}... ({} characters)", &out[..cut], out.chars().count()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_quoting_a_huge_value_is_bounded() {
        let value = "v".repeat(50_000_000 / 1000);
        let message = format!("invalid type: string \"{value}\", expected f64");
        let bounded = bounded_message(&message);
        assert!(
            bounded.starts_with("invalid type: string \"vvv"),
            "{bounded}"
        );
        assert!(
            bounded.ends_with("(50000 characters)\", expected f64"),
            "{bounded}"
        );
        assert!(bounded.len() < 200, "{bounded}");
        assert_eq!(bounded_message("key `a` is `b`"), "key `a` is `b`");
        let unclosed = format!("bad `{value}");
        assert!(bounded_message(&unclosed).len() < 150);
        let long_plain = "word ".repeat(1000);
        assert!(bounded_message(&long_plain).chars().count() < MESSAGE_CHARS + 30);
    }

    #[test]
    fn a_long_input_is_cut_on_a_character_boundary_and_says_its_length() {
        assert_eq!(excerpt("short"), "short");
        let exact = "x".repeat(EXCERPT_CHARS);
        assert_eq!(excerpt(&exact), exact);
        let long = "é".repeat(50_000);
        let quoted = excerpt(&long);
        assert!(quoted.starts_with(&"é".repeat(EXCERPT_CHARS)), "{quoted}");
        assert!(quoted.ends_with("... (50000 characters)"), "{quoted}");
        assert!(quoted.chars().count() < EXCERPT_CHARS + 30);
    }
}
