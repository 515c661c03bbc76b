"""How the generated C is compiled: the warnings every file must be clean under, each
build.profile's optimisation flags, and the directory `ahc build` adds inside a generated one.
Plain data, no graph: `ahc build` imports it without CasADi (half a second of its start)."""

# The warnings every generated file is clean under (with -std=c99 -pedantic -Wall -Wextra; `ahc
# build` and the tests add -Werror): what embedded code standards (MISRA C, CERT C) ask compilers
# to check beyond -Wall -Wextra: every extern function declared before its definition, no
# implicit narrowing or float-to-double promotion (which a float build on an FPU without
# doubles would pay for in software), no shadowing.
STRICT_WARNINGS = ("-Wmissing-prototypes", "-Wstrict-prototypes", "-Wshadow", "-Wconversion",
                   "-Wdouble-promotion", "-Wcast-qual", "-Wundef", "-Wvla", "-Wwrite-strings")

# build.profile -> the optimisation flags added to -std=c99 -pedantic -Wall -Wextra. -std=c99
# turns floating-point contraction off (ISO C), so native asks for it: a * b + c as one fused
# multiply-add, rounded once (results move by about 1e-16; never fast-math).
BUILD_PROFILES = {"portable": ("-O2",), "native": ("-O3", "-march=native", "-ffp-contract=fast")}

# What `ahc build` adds inside a generated directory; generate-c replaces it too.
BUILD_SUBDIR = "build"
