#include "ops/dispatch.h"

#include <atomic>
#include <cstdlib>
#include <mutex>
#include <utility>

#include "motionclr/error.h"

#if defined(__x86_64__) || defined(_M_X64)
#define MOTIONCLR_X86_64 1
#if defined(_MSC_VER) && !defined(__clang__)
#include <intrin.h>
#else
#include <cpuid.h>
#endif
#endif

#if defined(__aarch64__) || defined(_M_ARM64)
#define MOTIONCLR_ARM64 1
#if defined(__linux__)
#include <sys/auxv.h>  // getauxval (glibc, musl and Android's bionic)
#define MOTIONCLR_ARM64_HWCAP 1
#endif
#endif

namespace motionclr::kernels {

namespace {

#if defined(MOTIONCLR_X86_64)
struct Regs {
  uint32_t a = 0, b = 0, c = 0, d = 0;
};

// cpuid(leaf, subleaf); all zero when the leaf is past the CPU's maximum.
Regs cpuid(uint32_t leaf, uint32_t sub) {
  Regs r;
#if defined(_MSC_VER) && !defined(__clang__)
  int max_info[4] = {0, 0, 0, 0};
  __cpuid(max_info, static_cast<int>(leaf & 0x80000000u));
  if (static_cast<uint32_t>(max_info[0]) < leaf) return r;
  int v[4] = {0, 0, 0, 0};
  __cpuidex(v, static_cast<int>(leaf), static_cast<int>(sub));
  r.a = static_cast<uint32_t>(v[0]);
  r.b = static_cast<uint32_t>(v[1]);
  r.c = static_cast<uint32_t>(v[2]);
  r.d = static_cast<uint32_t>(v[3]);
#else
  unsigned a = 0, b = 0, c = 0, d = 0;
  if (__get_cpuid_count(leaf, sub, &a, &b, &c, &d) == 0) return r;
  r.a = a;
  r.b = b;
  r.c = c;
  r.d = d;
#endif
  return r;
}

// XCR0: the register state the OS saves on a context switch. Only valid when OSXSAVE is set.
uint64_t xcr0() {
#if defined(_MSC_VER) && !defined(__clang__)
  return _xgetbv(0);
#else
  uint32_t lo = 0, hi = 0;
  // The instruction itself (xgetbv ecx=0), so that this baseline file needs no -mxsave.
  __asm__ volatile(".byte 0x0f, 0x01, 0xd0" : "=a"(lo), "=d"(hi) : "c"(0));
  return (static_cast<uint64_t>(hi) << 32) | lo;
#endif
}

bool bit(uint32_t v, int i) { return ((v >> i) & 1u) != 0; }
#endif

#if defined(MOTIONCLR_ARM64_HWCAP)
// Bits of the Linux aarch64 auxiliary vector (arch/arm64/include/uapi/asm/hwcap.h), spelled out
// so that older C libraries without the HWCAP_* names build too.
constexpr unsigned long kHwcapAsimd = 1ul << 1;
constexpr unsigned long kHwcapFphp = 1ul << 9;
constexpr unsigned long kHwcapAsimdhp = 1ul << 10;
constexpr unsigned long kHwcapAsimddp = 1ul << 20;
constexpr unsigned long kHwcap2Bf16 = 1ul << 14;
#endif

CpuFeatures detect() {
  CpuFeatures f;
#if defined(MOTIONCLR_X86_64)
  f.x86 = true;
  const Regs l1 = cpuid(1, 0);
  f.sse42 = bit(l1.c, 20);
  f.popcnt = bit(l1.c, 23);
  f.fma = bit(l1.c, 12);
  f.avx = bit(l1.c, 28);
  f.f16c = bit(l1.c, 29);
  const bool osxsave = bit(l1.c, 27);
  if (osxsave) {
    const uint64_t x = xcr0();
    f.os_ymm = (x & 0x6u) == 0x6u;                // SSE and AVX state
    f.os_zmm = f.os_ymm && (x & 0xE0u) == 0xE0u;  // opmask, ZMM_Hi256, Hi16_ZMM
    f.os_amx = (x & 0x60000u) == 0x60000u;        // XTILECFG, XTILEDATA
  }
  const Regs l7 = cpuid(7, 0);
  f.avx2 = bit(l7.b, 5);
  f.avx512f = bit(l7.b, 16);
  f.avx512dq = bit(l7.b, 17);
  f.avx512bw = bit(l7.b, 30);
  f.avx512vl = bit(l7.b, 31);
  f.amx_bf16 = bit(l7.d, 22);
  f.amx_tile = bit(l7.d, 24);
  if (l7.a >= 1) f.avx512bf16 = bit(cpuid(7, 1).a, 5);
#endif
#if defined(MOTIONCLR_ARM64)
  f.arm64 = true;
  f.neon = true;  // mandatory in ARMv8-A (and what the compiler's default target assumes)
#if defined(MOTIONCLR_ARM64_HWCAP)
  const unsigned long hw = getauxval(AT_HWCAP);
#if defined(AT_HWCAP2)
  const unsigned long hw2 = getauxval(AT_HWCAP2);
#else
  const unsigned long hw2 = 0;
#endif
  // Reported for information: the library's baseline code already assumes NEON.
  f.asimd = (hw & kHwcapAsimd) != 0;
  f.fp16 = (hw & kHwcapFphp) != 0 && (hw & kHwcapAsimdhp) != 0;
  f.dotprod = (hw & kHwcapAsimddp) != 0;
  f.bf16 = (hw2 & kHwcap2Bf16) != 0;
#endif
#endif
  return f;
}

bool cpu_runs(Isa isa, const CpuFeatures& f) {
  const bool avx2 = f.avx && f.avx2 && f.fma && f.f16c && f.os_ymm;
  const bool avx512 = avx2 && f.avx512f && f.avx512bw && f.avx512dq && f.avx512vl && f.os_zmm;
  switch (isa) {
    case Isa::Generic:
      return true;
    case Isa::Avx2:
      return avx2;
    case Isa::Avx512:
      return avx512;
    case Isa::Avx512Bf16:
      return avx512 && f.avx512bf16;
    case Isa::Amx:
      return false;  // no AMX kernel family yet (ops/kernels.h)
    case Isa::Neon:
      return f.arm64 && f.neon;
  }
  return false;
}

const KernelTable* table_of(Isa isa) {
  switch (isa) {
    case Isa::Generic:
      return generic_table();
    case Isa::Avx2:
      return avx2_table();
    case Isa::Avx512:
      return avx512_table();
    case Isa::Avx512Bf16:
      return avx512bf16_table();
    case Isa::Amx:
      return nullptr;
    case Isa::Neon:
      return neon_table();
  }
  return nullptr;
}

// Lowest first: a build holds either the x86 families or neon, so the last runnable one is the
// best (neon on ARM64).
constexpr Isa kAll[] = {Isa::Generic, Isa::Neon, Isa::Avx2, Isa::Avx512, Isa::Avx512Bf16, Isa::Amx};

std::string runnable_list() {
  std::string s;
  for (Isa isa : runnable_isas()) s += std::string(s.empty() ? "" : ", ") + isa_name(isa);
  return s;
}

// Why `isa` cannot run here, for the refusal of MOTIONCLR_KERNEL.
std::string why_not(Isa isa) {
  if (isa == Isa::Amx)
    return "this build has no AMX kernel family (a CPU with AMX runs avx512bf16)";
  if (!table_of(isa)) {
    if (isa == Isa::Neon) return "this build does not include it (not an ARM64 build)";
    return "this build does not include it (not an x86-64 build, or the compiler "
           "could not target it)";
  }
  return std::string("this CPU lacks it (cpu: ") + [] {
    std::string s;
    for (const std::string& n : cpu_feature_names()) s += (s.empty() ? "" : " ") + n;
    return s.empty() ? std::string("no vector extensions") : s;
  }() + ")";
}

struct Choice {
  const KernelTable* table = nullptr;
  const char* reason = "cpuid";
};

Choice choose() {
  Choice c;
  const char* env = std::getenv("MOTIONCLR_KERNEL");
  if (env && *env) {
    c.table = &forced_table(env);
    c.reason = "MOTIONCLR_KERNEL";
    return c;
  }
  const std::vector<Isa> ok = runnable_isas();
  c.table = table_of(ok.back());
  return c;
}

std::mutex g_choice_mutex;
std::atomic<const KernelTable*> g_table{nullptr};
const char* g_reason = "cpuid";

}  // namespace

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::Generic:
      return "generic";
    case Isa::Avx2:
      return "avx2";
    case Isa::Avx512:
      return "avx512";
    case Isa::Avx512Bf16:
      return "avx512bf16";
    case Isa::Amx:
      return "amx";
    case Isa::Neon:
      return "neon";
  }
  return "unknown";
}

const CpuFeatures& cpu_features() {
  static const CpuFeatures f = detect();
  return f;
}

std::vector<std::string> cpu_feature_names() {
  const CpuFeatures& f = cpu_features();
  const std::pair<bool, const char*> named[] = {
      {f.sse42, "sse4.2"},
      {f.popcnt, "popcnt"},
      {f.avx && f.os_ymm, "avx"},
      {f.avx2, "avx2"},
      {f.fma, "fma"},
      {f.f16c, "f16c"},
      {f.avx512f, "avx512f"},
      {f.avx512bw, "avx512bw"},
      {f.avx512dq, "avx512dq"},
      {f.avx512vl, "avx512vl"},
      {f.avx512bf16, "avx512bf16"},
      {f.amx_tile, "amx-tile"},
      {f.amx_bf16, "amx-bf16"},
      {f.neon, "neon"},
      {f.asimd, "asimd"},
      {f.fp16, "fp16"},
      {f.dotprod, "dotprod"},
      {f.bf16, "bf16"},
  };
  std::vector<std::string> out;
  for (const auto& [has, name] : named)
    if (has) out.emplace_back(name);
  return out;
}

const KernelTable& forced_table(const std::string& want) {
  for (Isa isa : kAll) {
    if (want != isa_name(isa)) continue;
    if (!runnable(isa))
      throw Error("MOTIONCLR_KERNEL=" + want + " cannot be used: " + why_not(isa) +
                  "; kernels available here: " + runnable_list());
    return *table_of(isa);
  }
  throw Error("MOTIONCLR_KERNEL=" + want +
              " is not a kernel family: choose generic, neon, avx2, avx512, avx512bf16 or amx "
              "(available here: " +
              runnable_list() + ")");
}

bool runnable(Isa isa) { return table_of(isa) != nullptr && cpu_runs(isa, cpu_features()); }

std::vector<Isa> runnable_isas() {
  std::vector<Isa> out;
  for (Isa isa : kAll)
    if (runnable(isa)) out.push_back(isa);
  return out;
}

const KernelTable& active() {
  // One atomic load once chosen; the mutex orders the first choice, which may throw (a bad
  // MOTIONCLR_KERNEL) and is then made again by the next call.
  if (const KernelTable* t = g_table.load(std::memory_order_acquire)) return *t;
  const std::lock_guard<std::mutex> lock(g_choice_mutex);
  if (const KernelTable* t = g_table.load(std::memory_order_relaxed)) return *t;
  const Choice c = choose();
  g_reason = c.reason;
  g_table.store(c.table, std::memory_order_release);
  return *c.table;
}

namespace {
#if defined(MOTIONCLR_NATIVE_BUILD)
const char kBuildTargetMarker[] = "MOTIONCLR_BUILD_TARGET=native";
#else
const char kBuildTargetMarker[] = "MOTIONCLR_BUILD_TARGET=portable";
#endif
}  // namespace

const char* build_target() { return kBuildTargetMarker + sizeof("MOTIONCLR_BUILD_TARGET=") - 1; }

const char* active_name() { return isa_name(active().isa); }

const char* active_reason() {
  active();
  return g_reason;
}

}  // namespace motionclr::kernels
