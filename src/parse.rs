//! Values read from text, shared by the command line's flags and the settings they
//! fill (`TrainConfig` carries its own flags): each parser's error says what it expects.

/// A frame size: "180x320" → (180, 320), each side 32 to 8192.
pub fn size(text: &str) -> std::result::Result<(usize, usize), String> {
    let bad = || format!("expected HEIGHTxWIDTH, e.g. 180x320, each side 32 to 8192 (got {text:?})");
    let (h, w) = text.split_once(['x', 'X', '×']).ok_or_else(bad)?;
    let (h, w): (usize, usize) = (h.trim().parse().map_err(|_| bad())?, w.trim().parse().map_err(|_| bad())?);
    if h < 32 || w < 32 || h > 8192 || w > 8192 {
        return Err(bad());
    }
    Ok((h, w))
}

/// A count that must be at least 1.
pub fn positive(text: &str) -> std::result::Result<usize, String> {
    text.parse::<usize>().ok().filter(|&n| n > 0).ok_or_else(|| "must be at least 1".to_string())
}

/// A number that must be finite: NaN and the infinities are refused, naming the flag
/// (clap puts its name before this message).
pub fn finite(text: &str) -> std::result::Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("must be a finite number (got {text:?})")),
        Err(_) => Err(format!("expected a number (got {text:?})")),
    }
}

/// A finite number above zero.
pub fn finite_positive(text: &str) -> std::result::Result<f64, String> {
    match finite(text)? {
        v if v > 0.0 => Ok(v),
        v => Err(format!("must be above 0 (got {v})")),
    }
}

/// One of a configuration enum's serde names ("adam", "twenty_one", …).
pub fn serde_name<T: serde::de::DeserializeOwned>(text: &str) -> std::result::Result<T, String> {
    serde_json::from_value(serde_json::Value::String(text.to_string())).map_err(|e| e.to_string())
}
