//! `loadrig reproduce`: the paper's section 5 experiments on the simulated
//! rig, in lockstep, as tables beside the paper's numbers.

use std::fmt::Write as _;
use std::io::IsTerminal as _;
use std::path::PathBuf;

use anyhow::Context;
use loadrig_sim::SimConfig;

use loadrig_lab::experiments::paper::{
    self, Options, Reproduction, TorqueHold, paper_figures as pf,
};
use loadrig_lab::experiments::plots;
use loadrig_session::gains::GainSets;

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Write PNG figures (like the paper's figures 8-16) into this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Rig description; default: configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Folder with pd.toml, vs_pid.toml and arc.toml; default: the shipped
    /// configs/gains.
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// Physics step divisor of the step-independence check.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(2..=100))]
    pub fine_factor: u32,
    /// Instead of the paper's experiments: the hold spread of the position
    /// controllers at every clutch-rotor inertia of
    /// `INERTIA_SWEEP_KG_M2` (0.2e-3 to 1.3e-2 kg·m²) and with the clutch
    /// not mounted (about a minute on two cores).
    #[arg(long)]
    pub inertia_sweep: bool,
    /// With --inertia-sweep: only these controllers (PD, VS-PID, FC).
    #[arg(long, value_delimiter = ',', requires = "inertia_sweep")]
    pub controllers: Vec<String>,
}

pub fn run(args: ReproduceArgs) -> anyhow::Result<()> {
    let sim = match &args.rig {
        Some(p) => {
            SimConfig::load(p).with_context(|| format!("cannot use rig file {}", p.display()))?
        }
        None => SimConfig::ht04(),
    };
    let gains = match &args.gains {
        Some(d) => GainSets::load_dir(d)?,
        None => GainSets::shipped()?,
    };
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    // Progress on stderr (not with -q): one line rewritten in a terminal,
    // a line per tenth of each phase otherwise.
    let progress = tracing::enabled!(tracing::Level::WARN).then(|| {
        let terminal = std::io::stderr().is_terminal();
        let started = std::time::Instant::now();
        paper::Progress(std::sync::Arc::new(
            move |phase: &str, done: usize, total: usize| {
                let line = format!(
                    "reproduce: {phase} {done}/{total} runs, {:.0} s",
                    started.elapsed().as_secs_f64()
                );
                if terminal {
                    eprint!("\r{line}\x1b[K");
                    if done == total {
                        eprintln!();
                    }
                } else if done == total
                    || (done * 10 / total.max(1)) != ((done - 1) * 10 / total.max(1))
                {
                    eprintln!("{line}");
                }
            },
        ))
    });
    for w in gains.rig_warnings(
        sim.rig.clutch.rotor_inertia_kg_m2,
        sim.rig.stiffness_nm_per_rad(),
    ) {
        eprintln!("warning: {w}");
    }
    if args.inertia_sweep {
        let names: Vec<&str> = args.controllers.iter().map(String::as_str).collect();
        let rows = paper::reproduce::inertia_sweep(
            &sim,
            &gains,
            &names,
            &paper::reproduce::INERTIA_SWEEP_KG_M2,
            threads,
            progress.as_ref(),
        )
        .context("the inertia sweep failed")?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            print!("{}", spread_table(&rows));
        }
        return Ok(());
    }
    let (results, figures) = paper::reproduce(&Options {
        sim,
        gains,
        fine_factor: args.fine_factor,
        threads,
        progress,
    })
    .context("an experiment failed")?;
    if let Some(dir) = &args.plots {
        let files = plots::write_all(dir, &figures)?;
        if !args.json {
            eprintln!("wrote {} figures to {}", files.len(), dir.display());
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        print!("{}", tables(&results));
    }
    Ok(())
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("never".to_string(), |v| format!("{v:.prec$}"))
}

/// A time in seconds, or "never".
fn opt_s(v: Option<f64>) -> String {
    v.map_or("never".to_string(), |v| format!("{v:.2} s"))
}

/// The tables, laid out like the paper's Tables 2-4.
pub fn tables(r: &Reproduction) -> String {
    let mut s = String::new();
    for w in &r.rig_warnings {
        let _ = writeln!(s, "warning: {w}\n");
    }
    let p = &r.position;
    let _ = writeln!(
        s,
        "Table 2. Position loading, clutch uncoupled: absolute error per target (°)\n"
    );
    let _ = writeln!(
        s,
        "{:>10} | {:>9} {:>9} {:>9} | {:>9} {:>9} {:>9}",
        "target", "PD", "PD true", "paper", "VS-PID", "VS true", "paper"
    );
    for i in 0..3 {
        let (a, b) = (&p.pd.per_target[i], &p.vs_pid.per_target[i]);
        let _ = writeln!(
            s,
            "{:>9.0}° | {:>9.3} {:>9.3} {:>9.3} | {:>9.3} {:>9.3} {:>9.3}",
            a.target_deg,
            a.abs_error_deg,
            a.abs_error_true_deg,
            pf::PD_ABS_ERROR_DEG[i],
            b.abs_error_deg,
            b.abs_error_true_deg,
            pf::VS_PID_ABS_ERROR_DEG[i]
        );
    }
    let _ = writeln!(
        s,
        "{:>10} | {:>9.3} {:>9.3} {:>9.3} | {:>9.3} {:>9.3} {:>9.3}",
        "mean",
        p.pd.mean_error_deg,
        p.pd.mean_error_true_deg,
        pf::PD_MEAN_DEG,
        p.vs_pid.mean_error_deg,
        p.vs_pid.mean_error_true_deg,
        pf::VS_PID_MEAN_DEG
    );
    let _ = writeln!(
        s,
        "{:>10} | {:>8.3}% {:>9} {:>8.3}% | {:>8.3}% {:>9} {:>8.3}%",
        "relative",
        p.pd.relative_error_pct,
        "",
        pf::PD_RELATIVE_PCT,
        p.vs_pid.relative_error_pct,
        "",
        pf::VS_PID_RELATIVE_PCT
    );
    let _ = writeln!(
        s,
        "\nBeyond the paper, the friction-compensated loop (FC) on the same runs: \
         {:.3}°, {:.3}°, {:.3}° (true {:.3}°, {:.3}°, {:.3}°), mean {:.3}° (true {:.3}°)",
        p.fc.per_target[0].abs_error_deg,
        p.fc.per_target[1].abs_error_deg,
        p.fc.per_target[2].abs_error_deg,
        p.fc.per_target[0].abs_error_true_deg,
        p.fc.per_target[1].abs_error_true_deg,
        p.fc.per_target[2].abs_error_true_deg,
        p.fc.mean_error_deg,
        p.fc.mean_error_true_deg,
    );
    let _ = writeln!(
        s,
        "\nStep metrics (true shaft angle; settling to ±2 % of the step; RMS over the last 1 s, measured)\n"
    );
    let _ = writeln!(
        s,
        "{:>8} {:>8} | {:>10} {:>10} {:>10} {:>10} {:>12}",
        "ctrl", "target", "rise (s)", "settle (s)", "overshoot", "RMS (°)", "peak τ (N·m)"
    );
    for (name, c) in [("PD", &p.pd), ("VS-PID", &p.vs_pid), ("FC", &p.fc)] {
        for t in &c.per_target {
            let _ = writeln!(
                s,
                "{:>8} {:>7.0}° | {:>10} {:>10} {:>9.2}% {:>10.4} {:>12.2}",
                name,
                t.target_deg,
                opt(t.rise_time_s, 3),
                opt(t.settling_time_s, 3),
                t.overshoot_pct,
                t.rms_error_deg,
                t.peak_torque_nm
            );
        }
    }
    let _ = writeln!(
        s,
        "\nFriction sweep: mean absolute error over 100/200/300° (°), gains unchanged\n"
    );
    let _ = writeln!(
        s,
        "{:>9} {:>13} | {:>9} {:>9} | {:>9} {:>9}",
        "stiction", "(N·m output)", "PD", "PD true", "VS-PID", "VS true"
    );
    for f in &p.friction_sweep {
        let _ = writeln!(
            s,
            "{:>8.0}× {:>13.2} | {:>9.3} {:>9.3} | {:>9.3} {:>9.3}",
            f.stiction_scale,
            f.stiction_nm,
            f.pd_mean_error_deg,
            f.pd_mean_error_true_deg,
            f.vs_pid_mean_error_deg,
            f.vs_pid_mean_error_true_deg
        );
    }

    let t = &r.torque_constant;
    let _ = writeln!(
        s,
        "\nTable 3. Constant torque loading, ARC over the device servo, 10 N·m (hold window: last 2 s)\n"
    );
    let _ = writeln!(
        s,
        "{:>5} {:>6} | {:>9} {:>9} {:>9} | {:>9} {:>9} {:>10} {:>11} {:>9}",
        "run",
        "seed",
        "real",
        "paper",
        "abs err",
        "true",
        "RMS",
        "RMS true",
        "settle (s)",
        "ovs true"
    );
    for (i, run) in t.runs.iter().enumerate() {
        let _ = writeln!(
            s,
            "{:>5} {:>6} | {:>9.4} {:>9.3} {:>9.4} | {:>9.4} {:>9.4} {:>10.4} {:>11} {:>9.4}",
            i + 1,
            run.seed,
            run.real_nm,
            pf::TORQUE_REAL_NM[i],
            run.abs_error_nm,
            run.real_true_nm,
            run.rms_error_nm,
            run.rms_error_true_nm,
            opt(run.settling_time_s, 3),
            run.overshoot_true_nm
        );
    }
    let _ = writeln!(
        s,
        "mean error {:.4} N·m (true {:.4}; paper {:.3}), relative {:.4}% of 25 N·m (paper {:.3}%)",
        t.mean_error_nm,
        t.mean_error_true_nm,
        pf::TORQUE_MEAN_ERROR_NM,
        t.relative_error_pct,
        pf::TORQUE_RELATIVE_PCT
    );

    let st = &r.torque_staircase;
    let _ = writeln!(
        s,
        "\nTable 4. Load adding and shedding, ARC (each level 1.5 s, hold window: last 0.5 s)\n"
    );
    let _ = writeln!(
        s,
        "{:>8} | {:>9} {:>9} {:>9} {:>9} {:>11} {:>9}",
        "target", "real", "abs err", "true", "RMS true", "settle (s)", "ovs true"
    );
    for h in &st.steps {
        let _ = writeln!(
            s,
            "{:>8.2} | {:>9.4} {:>9.4} {:>9.4} {:>9.4} {:>11} {:>9.4}",
            h.target_nm,
            h.real_nm,
            h.abs_error_nm,
            h.real_true_nm,
            h.rms_error_true_nm,
            opt(h.settling_time_s, 3),
            h.overshoot_true_nm
        );
    }
    let _ = writeln!(
        s,
        "max abs error {:.4} N·m (true {:.4}; paper ≤ {:.2}), max settling {} s, max true overshoot {:.4} N·m",
        st.max_abs_error_nm,
        st.max_abs_error_true_nm,
        pf::STAIRCASE_MAX_ERROR_NM,
        opt(st.max_settling_time_s, 3),
        st.max_overshoot_true_nm
    );

    let l = &r.torque_lower_loop;
    let _ = writeln!(
        s,
        "\nFigure 15. Constant 10 N·m, ARC over three lower loops (hold window: last 2 s)\n"
    );
    let _ = writeln!(
        s,
        "{:>14} | {:>9} {:>10} {:>9} {:>11} {:>9}",
        "lower loop", "abs err", "RMS true", "RMS", "settle (s)", "ovs true"
    );
    let row = |s: &mut String, name: &str, h: &TorqueHold| {
        let _ = writeln!(
            s,
            "{:>14} | {:>9.4} {:>10.4} {:>9.4} {:>11} {:>9.4}",
            name,
            h.abs_error_nm,
            h.rms_error_true_nm,
            h.rms_error_nm,
            opt(h.settling_time_s, 3),
            h.overshoot_true_nm
        );
    };
    row(&mut s, "device servo", &l.device);
    row(&mut s, "PD (PC)", &l.pd);
    row(&mut s, "VS-PID (PC)", &l.vs_pid);

    let c = &r.physics_step_check;
    let _ = writeln!(
        s,
        "\nPhysics step check: default {:.0} µs against {}× finer (goal: angle within one encoder count = {:.3}°, torque within 0.002 N·m)\n",
        c.default_step_s * 1e6,
        c.fine_factor,
        c.encoder_count_deg
    );
    for row in &c.rows {
        match (
            row.angle_default_deg,
            row.angle_fine_deg,
            row.torque_default_nm,
            row.torque_fine_nm,
        ) {
            (Some(a), Some(b), _, _) => {
                let _ = writeln!(
                    s,
                    "{:>14}: true angle {a:.4}° vs {b:.4}°  (Δ {:.4}°)",
                    row.experiment,
                    (a - b).abs()
                );
            }
            (_, _, Some(a), Some(b)) => {
                let _ = writeln!(
                    s,
                    "{:>14}: true torque {a:.5} vs {b:.5} N·m  (Δ {:.5} N·m)",
                    row.experiment,
                    (a - b).abs()
                );
            }
            _ => {}
        }
    }
    let _ = writeln!(
        s,
        "max Δ angle {:.4}°, max Δ torque {:.5} N·m",
        c.max_angle_diff_deg, c.max_torque_diff_nm
    );
    let b = &r.robustness;
    let _ = writeln!(
        s,
        "\nRobustness: drive trips over {} held-out seeds ({}-{}), slewed steps as above; with a prompt host and with the host stalls measured on this machine (3/s, 3-40 ms)\n",
        b.seeds,
        b.first_seed,
        b.first_seed + b.seeds - 1
    );
    for row in &b.rows {
        let _ = writeln!(
            s,
            "{:>20}, {:<16} {:<13} {:>3} of {:>3} tripped{}",
            row.controller,
            row.experiment,
            if row.host_stalls {
                "host stalls"
            } else {
                "prompt host"
            },
            row.trips,
            row.runs,
            row.first_trip
                .as_ref()
                .map_or(String::new(), |t| format!("  (first: {t})"))
        );
    }
    let f = &r.floors;
    let _ = writeln!(
        s,
        "\nResolution floors (HT04 CAN fields, sensors; twist at the series stiffness)\n\n\
         position command / reply LSB  {:.4}° = {:.2} N·m of twist\n\
         torque command LSB            {:.4} N·m\n\
         velocity command LSB          {:.4} rad/s\n\
         shaft encoder count           {:.4}° = {:.2} N·m of twist\n\
         transducer ADC code           {:.4} N·m",
        f.position_command_lsb_deg,
        f.position_command_lsb_twist_nm,
        f.torque_command_lsb_nm,
        f.velocity_lsb_rad_s,
        f.shaft_encoder_count_deg,
        f.shaft_encoder_count_twist_nm,
        f.transducer_lsb_nm
    );
    let _ = writeln!(
        s,
        "\nHolding {:.0}° (last second): torque ripple RMS about the mean, largest shaft deviation (goal: ≤ 0.05 N·m, ≤ 1 count)\n",
        r.hold_ripple.first().map_or(f64::NAN, |h| h.target_deg)
    );
    for h in &r.hold_ripple {
        let _ = writeln!(
            s,
            "{:>7}, clutch {:<11} measured {:.4} N·m, true {:.4} N·m, shaft {:.2} counts",
            h.controller,
            if h.clutch_mounted {
                "mounted"
            } else {
                "not mounted"
            },
            h.torque_rms_nm,
            h.torque_rms_true_nm,
            h.shaft_max_dev_counts
        );
    }
    let _ = writeln!(
        s,
        "\nHolding each of {} targets, {:.0}° to {:.0}° every {:.0}° (neither the paper's nor the tuning's): \
         targets beyond one count, shaft deviation median / largest (at), largest ripple, dead zone of the proportional action\n",
        paper::HOLD_SPREAD_TARGETS,
        paper::HOLD_SPREAD_FIRST_DEG,
        paper::hold_spread_targets_deg()
            .last()
            .copied()
            .unwrap_or(f64::NAN),
        paper::HOLD_SPREAD_STEP_DEG,
    );
    s.push_str(&spread_table(&r.hold_spread));
    let _ = writeln!(
        s,
        "\nARC over the device servo per lower-loop strategy (results above: {})\n",
        r.lower_loop_strategy
    );
    for st in &r.device_servo_strategies {
        let _ = writeln!(
            s,
            "{:>9}: constant mean error {} N·m (true {}, true RMS {}); staircase max error {} N·m (true {}){}",
            st.lower_loop_strategy,
            opt(st.constant_mean_error_nm, 4),
            opt(st.constant_mean_error_true_nm, 4),
            opt(st.constant_rms_error_true_nm, 4),
            opt(st.staircase_max_abs_error_nm, 4),
            opt(st.staircase_max_abs_error_true_nm, 4),
            st.trip
                .as_ref()
                .map_or(String::new(), |t| format!("; stopped: {t}"))
        );
    }
    let p = &r.precision;
    let _ = writeln!(
        s,
        "\nTables 3 and 4 at the ends of the ranges (ARC over the device servo; \
         settling in ±2 % of the step and in ±{} N·m; the motor side's stick-slip \
         step is {:.3} N·m; the paper's staircase, slowest step into ±{} N·m: {})\n",
        p.settling_band_abs_nm,
        p.stick_slip_step_nm,
        p.settling_band_abs_nm,
        opt_s(p.staircase_max_settling_time_band_s),
    );
    for row in &p.rows {
        let _ = writeln!(
            s,
            "{:>26} ({:.0} N·m/rad, rotor {:.1e} kg·m²): constant mean error {} N·m (true {}, \
             true RMS {}); staircase max error {} N·m (true {}), settling {} (±{} N·m: {}){}",
            row.case,
            row.stiffness_nm_per_rad,
            row.clutch_rotor_inertia_kg_m2,
            opt(row.constant_mean_error_nm, 4),
            opt(row.constant_mean_error_true_nm, 4),
            opt(row.constant_rms_error_true_nm, 4),
            opt(row.staircase_max_abs_error_nm, 4),
            opt(row.staircase_max_abs_error_true_nm, 4),
            opt_s(row.staircase_max_settling_time_s),
            p.settling_band_abs_nm,
            opt_s(row.staircase_max_settling_time_band_s),
            row.trip
                .as_ref()
                .map_or(String::new(), |t| format!("; stopped: {t}"))
        );
    }
    let _ = writeln!(
        s,
        "\n{:.0} s of rig time simulated in {:.2} s of wall time",
        r.simulated_time_s, r.wall_time_s
    );
    s
}

/// One line per hold spread: targets beyond one count, deviations, ripple,
/// dead zone, stopped runs.
fn spread_table(rows: &[paper::HoldSpread]) -> String {
    let mut s = String::new();
    for h in rows {
        let trips = if h.trips > 0 {
            format!(
                ", {} runs stopped: {}",
                h.trips,
                h.first_trip.as_deref().unwrap_or("")
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "{:>7}, clutch {:<27} {:>2} of {} beyond one count, {:.2} / {:.2} counts (at {:.0}°), \
             ripple ≤ {:.4} N·m (true {:.4}), dead zone {:.2} counts{trips}",
            h.controller,
            match h.clutch_rotor_inertia_kg_m2 {
                Some(j) => format!("mounted, rotor {j:.1e} kg·m²"),
                None => "not mounted".to_string(),
            },
            h.targets_over_one_count,
            h.targets,
            h.shaft_median_dev_counts,
            h.shaft_max_dev_counts,
            h.worst_target_deg,
            h.torque_rms_max_nm,
            h.torque_rms_true_max_nm,
            h.dead_zone_counts,
        );
    }
    s
}
