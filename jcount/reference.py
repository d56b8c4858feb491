"""Every number quoted from the paper (Pecyna, Cangelosi & Di Nuovo 2020; its text, as
its figures are not in the source we have) and from the children's study it compares
with (Alibali & DiRusso 1999): the one place the reports, the findings table and the
analysis read them from."""

# The children of Alibali & DiRusso (1999), small sets (7-10), percent correct.
CHILDREN = {"count_point": 0.825, "count_nopoint": 0.50, "puppet": 0.775}
CHILDREN_N = 20
CHILDREN_TRIALS = 2         # small-set trials per child and condition
CHILDREN_MEAN = sum(CHILDREN.values()) / len(CHILDREN)      # 0.70: Study 3's target


# What the paper reports (its text; the figures are not in the source we have).
PAPER = {
    1: {"figure": "Fig. 9", "length": 2000,
        "anova": "F(2, 87) = 8.57, p = 0.004",
        "tukey": {"count_point-count_nopoint": "p = 0.032", "count_point-puppet": "p < 0.001",
                  "count_nopoint-puppet": "p = 0.282"},
        "finding": "pointing best, puppet worst (counting with pointing > without > puppet)"},
    2: {"figure": "Fig. 10", "length": 2000,
        "anova": "F(2, 87) = 10.82, p < 0.001",
        "tukey": {"count_point-count_nopoint": "p < 0.001", "count_point-puppet": "p = 0.964",
                  "count_nopoint-puppet": "p < 0.001"},
        "finding": "puppet ~ pointing > no pointing"},
    3: {"figure": "Figs. 11-14", "length": 1050,
        "anova": "F(2, 87) = 30.13, p < 0.001",
        "tukey": {"count_point-count_nopoint": "p < 0.001", "count_point-puppet": "p = 0.004",
                  "count_nopoint-puppet": "p < 0.001"},
        "children": {"count_point": "t(48) = 0.13, p = 0.896",
                     "count_nopoint": "t(48) = 1.19, p = 0.240",
                     "puppet": "t(48) = 0.76, p = 0.450"},
        "distance": {"count_point": "t(58) = 0.81, p = 0.420 (close better, n.s.)",
                     "puppet": "t(58) = 1.02, p = 0.311 (close better, n.s.)"},
        "set_size": {"count_point": "t(58) = 6.39, p < 0.001", "count_nopoint":
                     "t(58) = 11.55, p < 0.001", "puppet": "t(58) = 6.02, p < 0.001"},
        "mean_counting": {"2000": 0.93, "1050": 0.721},
        "finding": "at the chosen L: pointing > puppet > no pointing, and no condition "
                   "different from the children"},
}
