//! `index.html`: the tables and figures on one self-contained page (inline CSS, figures as
//! relative `<img src="figures/….svg">`), readable offline with no external resource.

use super::figures::Figure;
use super::tables::{Grid, Tables};

/// Text escaped for HTML element content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// The files of the output directory the page links to, with what they hold.
#[derive(Debug, Clone)]
pub struct Download {
    /// Path relative to the output directory.
    pub file: String,
    /// What it is.
    pub what: String,
}

/// What the page says about the run.
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// One line per fact: (label, value).
    pub facts: Vec<(String, String)>,
}

const STYLE: &str = "body{font-family:sans-serif;margin:16px auto;padding:0 16px;max-width:1400px;\
box-sizing:border-box;color:#222;line-height:1.4}\
.tables{display:flex;flex-wrap:wrap;gap:0 40px;align-items:flex-start}.tables>div{flex:1 1 560px;max-width:680px}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:.5em 0 1em}td,th{border:1px solid #ccc;padding:3px 9px}\
th{background:#f2f2f2}td.n{text-align:right;font-variant-numeric:tabular-nums}\
p.note{color:#555;font-size:.92em;max-width:60em}figure{margin:1em 0 2em}\
figure img{max-width:100%;border:1px solid #ddd}figcaption{color:#444;font-size:.92em;max-width:70em}\
nav a{margin-right:1em}dl{display:grid;grid-template-columns:max-content auto;gap:2px 16px}dt{color:#555}dd{margin:0}";

fn table_html(g: &Grid) -> String {
    let mut h = format!(
        "<h3 id=\"{}\">{}</h3>\n<p class=\"note\">{}</p>\n<table>\n<tr>",
        g.id,
        escape(&g.title),
        escape(&g.note)
    );
    for c in &g.header {
        h.push_str(&format!("<th>{}</th>", escape(c)));
    }
    h.push_str("</tr>\n");
    for row in &g.rows {
        h.push_str("<tr>");
        for (i, cell) in row.iter().enumerate() {
            let class = if i == 0 || matches!(cell, super::tables::Cell::Text(_)) { "" } else { " class=\"n\"" };
            h.push_str(&format!("<td{class}>{}</td>", escape(&cell.display())));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
    h
}

/// The page.
pub fn index_html(info: &RunInfo, tables: &Tables, figures: &[Figure], downloads: &[Download]) -> String {
    let mut h = String::from("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n");
    h.push_str("<title>magtrack analysis</title>\n");
    h.push_str(&format!("<style>{STYLE}</style>\n</head>\n<body>\n<h1>magtrack analysis</h1>\n"));
    h.push_str("<nav><a href=\"#run\">Run</a><a href=\"#tables\">Tables</a><a href=\"#figures\">Figures</a>");
    h.push_str("<a href=\"#files\">Files</a></nav>\n<h2 id=\"run\">Run</h2>\n<dl>\n");
    for (k, v) in &info.facts {
        h.push_str(&format!("<dt>{}</dt><dd>{}</dd>\n", escape(k), escape(v)));
    }
    h.push_str("</dl>\n<h2 id=\"tables\">Tables</h2>\n<div class=\"tables\">\n");
    for g in tables.grid() {
        h.push_str(&format!("<div>\n{}</div>\n", table_html(&g)));
    }
    h.push_str("</div>\n");
    h.push_str("<h2 id=\"figures\">Figures</h2>\n");
    for f in figures {
        h.push_str(&format!(
            "<figure id=\"{id}\">\n<h3>{title}</h3>\n<img src=\"figures/{file}\" alt=\"{title}\">\n\
             <figcaption>{caption}</figcaption>\n</figure>\n",
            id = escape(f.file.trim_end_matches(".svg")),
            title = escape(&f.title),
            file = escape(f.file),
            caption = escape(&f.caption)
        ));
    }
    h.push_str("<h2 id=\"files\">Files</h2>\n<ul>\n");
    for d in downloads {
        h.push_str(&format!("<li><a href=\"{0}\">{0}</a>: {1}</li>\n", escape(&d.file), escape(&d.what)));
    }
    h.push_str("</ul>\n</body>\n</html>\n");
    h
}
