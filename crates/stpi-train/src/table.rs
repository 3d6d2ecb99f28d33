//! The per-group parameter table printed by `--dry-run` and at the start of every phase.

use std::fmt::Write;

use burn::module::Module;
use stpi_model::groups::{Group, parameter_table};

/// One row per group (parameters, trainable or frozen), then the totals. Counts come from
/// shapes, so a lazily-built model is never allocated; `planned_lora` adds adapters not yet
/// attached (the dry run counts them without building them).
pub fn group_table<M: Module>(model: &M, trainable: &[Group], planned_lora: usize) -> String {
    let (mut table, _) = parameter_table(model);
    for (group, count) in &mut table {
        if *group == Group::LlmLora {
            *count += planned_lora;
        }
    }
    let mut out = String::new();
    let mut totals = [0usize; 2];
    writeln!(out, "{:<18} {:>15}  state", "group", "parameters").expect("writing to a String");
    for (group, count) in table {
        if count == 0 {
            continue;
        }
        let is_trainable = trainable.contains(&group);
        totals[usize::from(is_trainable)] += count;
        let state = if is_trainable { "trainable" } else { "frozen" };
        writeln!(
            out,
            "{:<18} {:>15}  {state}",
            group.name(),
            thousands(count)
        )
        .expect("writing to a String");
    }
    for (name, n) in [
        ("trainable", totals[1]),
        ("frozen", totals[0]),
        ("total", totals[0] + totals[1]),
    ] {
        writeln!(out, "{name:<18} {:>15}", thousands(n)).expect("writing to a String");
    }
    out
}

pub fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn thousands_groups_digits() {
        assert_eq!(super::thousands(2_508_531_712), "2,508,531,712");
        assert_eq!(super::thousands(999), "999");
    }
}
