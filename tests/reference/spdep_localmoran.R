# Record spdep's localmoran() figures for tests/test_spatial.py (R is not needed to run the tests).
#
#   Rscript tests/reference/spdep_localmoran.R      (from the repository root)
#
# Cases: "columbus" (spData's columbus.gal and CRIME, spdep's own example) and "tissue"
# (tissue_values.csv / tissue_edges.csv, written by make_spdep_inputs.py). For each case the
# edge list actually used and every combination of conditional = TRUE/FALSE and
# mlvar = TRUE/FALSE (alternative = "two.sided", binary row-standardised weights "W")
# are written to spdep_localmoran_<case>.csv with 17 significant digits.
suppressPackageStartupMessages({library(spdep); library(sf)})
here <- "tests/reference"
fmt <- function(v) sprintf("%.17g", v)

record <- function(case, x, nb, ids) {
  lw <- nb2listw(nb, style = "W")
  edges <- data.frame(focal = rep(ids, card(nb)),
                      neighbor = ids[unlist(lapply(nb, function(v) v[v > 0]))])
  write.csv(edges, file.path(here, sprintf("spdep_edges_%s.csv", case)), row.names = FALSE)
  out <- NULL
  for (cond in c(TRUE, FALSE)) for (ml in c(TRUE, FALSE)) {
    r <- localmoran(x, lw, conditional = cond, mlvar = ml, alternative = "two.sided")
    out <- rbind(out, data.frame(id = ids, x = fmt(x), conditional = cond, mlvar = ml,
                                 Ii = fmt(r[, 1]), E.Ii = fmt(r[, 2]), Var.Ii = fmt(r[, 3]),
                                 Z.Ii = fmt(r[, 4]), p = fmt(r[, 5])))
  }
  write.csv(out, file.path(here, sprintf("spdep_localmoran_%s.csv", case)), row.names = FALSE,
            quote = FALSE)
}

col <- st_read(system.file("shapes/columbus.shp", package = "spData"), quiet = TRUE)
nb <- read.gal(system.file("weights/columbus.gal", package = "spData"))
record("columbus", col$CRIME, nb, as.integer(attr(nb, "region.id")))

v <- read.csv(file.path(here, "tissue_values.csv"))
e <- read.csv(file.path(here, "tissue_edges.csv"))
ids <- v$id
nb <- lapply(ids, function(i) sort(match(e$neighbor[e$focal == i], ids)))
class(nb) <- "nb"
attr(nb, "region.id") <- as.character(ids)
nb <- sym.attr.nb(nb)
record("tissue", v$x, nb, ids)
writeLines(sprintf("spdep %s, R %s", packageVersion("spdep"), getRversion()),
           file.path(here, "spdep_version.txt"))
