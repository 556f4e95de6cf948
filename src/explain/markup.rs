//! Text made safe for the report's HTML: escaped content and attribute values, and
//! paths as `src` URLs.

/// Text as HTML content or a double-quoted attribute value: &, <, > and " escaped.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// A path inside the report folder as an `src` value: every byte but RFC 3986's
/// unreserved ones and `/` percent-encoded, so that a file named `cam#1.jpg`, `q?x.jpg`,
/// `50%.jpg`, `a b.jpg` or `é.jpg` is the file the browser loads (and no character of
/// it can end the attribute).
pub fn url(path: &str) -> String {
    use percent_encoding::{utf8_percent_encode, AsciiSet, NON_ALPHANUMERIC};
    const KEEP: &AsciiSet = &NON_ALPHANUMERIC.remove(b'-').remove(b'.').remove(b'_').remove(b'~').remove(b'/');
    utf8_percent_encode(path, KEEP).to_string()
}
