/* No FMA contraction in any build of these sources (issue 26, item 5).
 *
 * Included first by every C file of the FMUs (the CasADi-generated files get the #include
 * prepended by fmu_build), so an importer that rebuilds an FMU from sources/ gets the shipped
 * binary's results bit for bit whatever its flags: a fused a * b + c rounds once, not twice, and
 * gcc contracts by default outside ISO mode (-std=gnu99, CMake's default) and with
 * -ffp-contract=fast, which moved aarch64 results by 2.8e-14 from the first step.
 *
 * gcc ignores the standard pragma, so it gets its own (checked: no fmadd on aarch64 with
 * -std=gnu99 -O3 -ffp-contract=fast); it comes before any system header so that header's inline
 * functions carry the same option (gcc does not inline across different optimize options).
 * clang honours the standard pragma, except under -ffp-contract=fast, which by clang's own
 * documentation overrides every pragma (use -ffp-contract=on or fast-honor-pragmas there).
 * MSVC has its own spelling and does not contract under /fp:precise anyway.
 */
#ifndef NWMR_FP_CONTRACT_H
#define NWMR_FP_CONTRACT_H
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#elif defined(_MSC_VER)
#pragma fp_contract(off)
#else
#pragma STDC FP_CONTRACT OFF
#endif
#endif
