//! Where in a config's text a key is, for errors that name its full path and line.

/// The full dotted path of the key whose name or value covers byte `offset` of `text`
/// (`studies.bc.sessions[1].minutes`), for parse errors that point at one.
pub(super) fn key_path_at(text: &str, offset: usize) -> Option<String> {
    use toml::de::{DeTable, DeValue};
    fn in_value(value: &toml::Spanned<DeValue<'_>>, name: String, offset: usize) -> Option<String> {
        match value.get_ref() {
            DeValue::Table(t) => in_table(t, &name, offset),
            DeValue::Array(items) => items.iter().enumerate().find_map(|(i, item)| in_value(item, format!("{name}[{i}]"), offset)),
            _ => value.span().contains(&offset).then_some(name),
        }
    }
    fn in_table(table: &DeTable<'_>, prefix: &str, offset: usize) -> Option<String> {
        table.iter().find_map(|(key, value)| {
            let name = if prefix.is_empty() { key.get_ref().to_string() } else { format!("{prefix}.{}", key.get_ref()) };
            if key.span().contains(&offset) { Some(name) } else { in_value(value, name, offset) }
        })
    }
    let doc = DeTable::parse(text).ok()?;
    in_table(doc.get_ref(), "", offset)
}

/// The table a `[section]` header at byte `offset` opens (`gate.rule`), for errors about a whole
/// section (an enum table with two keys, say), which toml points at its header.
pub(super) fn header_at(text: &str, offset: usize) -> Option<String> {
    let rest = text.get(offset..)?.lines().next()?.trim();
    let inner = rest.strip_prefix("[[").and_then(|r| r.split("]]").next()).or_else(|| rest.strip_prefix('[').and_then(|r| r.split(']').next()))?;
    let key: String = inner.split('.').map(|part| part.trim().trim_matches('"')).collect::<Vec<_>>().join(".");
    (!key.is_empty()).then_some(key)
}

/// The line (1-based) where dotted `key` (`studies.bc.sessions[0].minutes`) is set in `text`,
/// or the deepest part of it that is.
pub(crate) fn line_of_key(text: &str, key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table: &DeTable<'_> = doc.get_ref();
    let mut found = None;
    for part in key.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((name, rest)) => (name, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let Some((k, mut value)) = table.iter().find(|(k, _)| k.get_ref() == name) else { break };
        found = Some(k.span().start);
        if let (Some(i), DeValue::Array(items)) = (index, value.get_ref()) {
            let Some(item) = items.get(i) else { break };
            found = Some(item.span().start);
            value = item;
        }
        match value.get_ref() {
            DeValue::Table(t) => table = t,
            _ => break,
        }
    }
    found.map(|offset| text[..offset.min(text.len())].matches('\n').count() + 1)
}
