"""Bad options of ``capsule-cosim analyze``: each is refused with one line naming the
option and the value (``bad_input_cases.check_refused``), before any loop is built."""

from __future__ import annotations

from bad_input_cases import Case, good_folder, refusal_test

ANALYZE_CASES = [
    Case(
        "analyze-step-zero",
        good_folder,
        lambda p, i: ["analyze", "--step-deg", "0", "--out", str(i.tmp / "a")],
        2,
        ("--step-deg 0", "[0.01, 90]"),
    ),
    *(
        Case(
            f"analyze-{option.lstrip('-')}-{value}",
            lambda i: i.tmp,
            # a cheap analysis, the option under test given last (the last one counts)
            lambda p, i, option=option, value=value: [
                *("analyze", "--no-margins", "--step-deg", "45", "--mpc-rates", "10"),
                *("--camera-rates", "30", option, value, "--out", str(i.tmp / "a")),
            ],
            2,
            needles,
        )
        for option, value, needles in (
            # 9e10 pitches: numpy could not allocate the grid
            ("--step-deg", "1e-9", ("--step-deg 1e-09", "[0.01, 90]")),
            # the input-delay search would double towards it for ever
            ("--max-delay-s", "1e300", ("--max-delay-s 1e+300", "(0, 20] s")),
            ("--max-delay-s", "21", ("--max-delay-s 21.0", "(0, 20] s")),
            ("--camera-rates", "abc", ("--camera-rates 'abc'", "comma-separated numbers")),
            # clocks of 4.995, 30 and 50 Hz repeat every 200 s (the last --mpc-rates counts)
            ("--mpc-rates", "4.995", ("--mpc-rates: rate 4.995 Hz", "repeat every 200 s")),
            ("--mpc-rates", "0.33333333", ("--mpc-rates: rate = 0.33333333 Hz", "no exact period")),
            ("--mpc-rates", "150", ("--mpc-rates: rate = 150 Hz", "N_p = 300 is out of range")),
            ("--camera-rates", "2000", ("--camera-rates: rate = 2000 Hz", "at most 1000 Hz")),
            ("--camera-rates", "-1", ("--camera-rates: rate -1: expected a positive rate",)),
            ("--mpc-rates", "nan", ("--mpc-rates: rate nan: expected a positive rate",)),
        )
    ),
]


test_bad_analyze_option_is_one_line_naming_it = refusal_test(ANALYZE_CASES)
