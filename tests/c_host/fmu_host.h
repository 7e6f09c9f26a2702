/* A minimal Python-free FMI importer for the tests: reads an extracted FMU's
 * modelDescription.xml (FMI 2.0 or 3.0, co-simulation), dlopen()s its binary and resolves the
 * functions the hosts call. Header-only (static functions), shared by fmu_runner.c and fmi_fuzz.c.
 * The XML reading is deliberately small: attributes of the root, of <CoSimulation> and of each
 * variable element; enough for the FMUs this project writes and fmpy's container FMU.
 */
#ifndef FMU_HOST_H
#define FMU_HOST_H

#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

/* The platform the host is built for: where it looks for the FMU's binary (overridable with -D,
 * or at run time with host_load's `platform`), and how it loads it. Cross-built for Windows
 * (mingw-w64, run under wine) and aarch64 Linux (run under qemu-aarch64). */
#if defined(_WIN32)
#include <windows.h>
#define HOST_EXT ".dll"
#ifndef HOST_PLATFORM_FMI2
#define HOST_PLATFORM_FMI2 "win64"
#endif
#ifndef HOST_PLATFORM_FMI3
#define HOST_PLATFORM_FMI3 "x86_64-windows"
#endif
/* msvcrt's strtod is not correctly rounded everywhere; mingw-w64's own is */
#define strtod __mingw_strtod
static inline void *host_dlopen(const char *path) { return (void *)LoadLibraryA(path); }
static inline void *host_dlsym(void *lib, const char *name) { return (void *)(size_t)GetProcAddress((HMODULE)lib, name); }
static inline void host_dlclose(void *lib) { FreeLibrary((HMODULE)lib); }
static inline const char *host_dlerror(void) {
    static char buf[64];
    snprintf(buf, sizeof buf, "LoadLibrary failed, error %lu", (unsigned long)GetLastError());
    return buf;
}
static inline char *host_realpath(const char *p, char *out) { return _fullpath(out, p, PATH_MAX); }
#else
#include <dlfcn.h>
#define HOST_EXT ".so"
#ifndef HOST_PLATFORM_FMI2
#if defined(__aarch64__)
#define HOST_PLATFORM_FMI2 "aarch64-linux"
#else
#define HOST_PLATFORM_FMI2 "linux64"
#endif
#endif
#ifndef HOST_PLATFORM_FMI3
#if defined(__aarch64__)
#define HOST_PLATFORM_FMI3 "aarch64-linux"
#else
#define HOST_PLATFORM_FMI3 "x86_64-linux"
#endif
#endif
static inline void *host_dlopen(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static inline void *host_dlsym(void *lib, const char *name) { return dlsym(lib, name); }
static inline void host_dlclose(void *lib) { dlclose(lib); }
static inline const char *host_dlerror(void) { return dlerror(); }
static inline char *host_realpath(const char *p, char *out) { return realpath(p, out); }
#endif

typedef struct {
    char name[256];
    unsigned vr;
    char causality[24];
    char variability[24];
    char type;          /* 'R' Real/Float64, 'I' Integer/Int32, 'B' Boolean, 'S' String, 'O' other */
} HostVar;

typedef struct {
    int version;        /* 2 or 3 */
    char guid[256];     /* guid (FMI 2) or instantiationToken (FMI 3) */
    char id[256];       /* CoSimulation modelIdentifier */
    char dir[PATH_MAX];
    HostVar *vars;
    int n;
    void *lib;
} HostFMU;

static inline void host_unescape(char *s) {
    static const char *ent[][2] = {{"&amp;", "&"}, {"&lt;", "<"}, {"&gt;", ">"}, {"&quot;", "\""}, {"&apos;", "'"}};
    char *w = s;
    for (const char *r = s; *r;) {
        int done = 0;
        for (size_t k = 0; k < 5 && !done; k++) {
            size_t n = strlen(ent[k][0]);
            if (!strncmp(r, ent[k][0], n)) { *w++ = ent[k][1][0]; r += n; done = 1; }
        }
        if (!done) *w++ = *r++;
    }
    *w = 0;
}

/* value of attribute `key` inside the start tag [tag, end); 0 if missing */
static inline int host_attr(const char *tag, const char *end, const char *key, char *out, size_t len) {
    char pat[64];
    snprintf(pat, sizeof pat, " %s=\"", key);
    for (const char *p = tag; p && p < end; p++) {
        p = strstr(p, pat);
        if (!p || p >= end) break;
        const char *v = p + strlen(pat), *q = strchr(v, '"');
        if (!q || q > end) return 0;
        size_t n = (size_t)(q - v) < len - 1 ? (size_t)(q - v) : len - 1;
        memcpy(out, v, n);
        out[n] = 0;
        host_unescape(out);
        return 1;
    }
    return 0;
}

static inline char * host_read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) { free(buf); buf = NULL; }
    if (buf) buf[n] = 0;
    fclose(f);
    return buf;
}

static inline int host_add_var(HostFMU *m, const char *tag, const char *end, char type) {
    HostVar v;
    memset(&v, 0, sizeof v);
    char vr[32];
    if (!host_attr(tag, end, "name", v.name, sizeof v.name) || !host_attr(tag, end, "valueReference", vr, sizeof vr))
        return 0;
    v.vr = (unsigned)strtoul(vr, NULL, 10);
    if (!host_attr(tag, end, "causality", v.causality, sizeof v.causality)) strcpy(v.causality, "local");
    if (!host_attr(tag, end, "variability", v.variability, sizeof v.variability)) strcpy(v.variability, "continuous");
    v.type = type;
    HostVar *nv = realloc(m->vars, sizeof(HostVar) * (size_t)(m->n + 1));
    if (!nv) return -1;
    m->vars = nv;
    m->vars[m->n++] = v;
    return 1;
}

static inline char host_type_of(const char *tag, size_t n) {
    static const struct { const char *name; char type; } T[] = {
        {"Real", 'R'}, {"Float64", 'R'}, {"Integer", 'I'}, {"Int32", 'I'}, {"Boolean", 'B'}, {"String", 'S'},
        {"Float32", 'O'}, {"Int8", 'O'}, {"UInt8", 'O'}, {"Int16", 'O'}, {"UInt16", 'O'}, {"UInt32", 'O'},
        {"Int64", 'O'}, {"UInt64", 'O'}, {"Enumeration", 'O'}, {"Binary", 'O'}, {"Clock", 'O'}};
    for (size_t k = 0; k < sizeof T / sizeof T[0]; k++)
        if (strlen(T[k].name) == n && !strncmp(tag, T[k].name, n)) return T[k].type;
    return 0;
}

/* Read dir/modelDescription.xml and load the binary from binaries/<platform>/ (NULL: the
 * host's own platform folder). Returns 0, or nonzero with err filled. */
static inline int host_load_from(HostFMU *m, const char *dir, const char *platform, char *err, size_t len) {
    memset(m, 0, sizeof *m);
    if (!host_realpath(dir, m->dir)) { snprintf(err, len, "%s: no such directory", dir); return 1; }
    char path[PATH_MAX + 64];
    snprintf(path, sizeof path, "%s/modelDescription.xml", m->dir);
    char *xml = host_read_file(path);
    if (!xml) { snprintf(err, len, "cannot read %s", path); return 1; }
    const char *root = strstr(xml, "<fmiModelDescription"), *root_end = root ? strchr(root, '>') : NULL;
    char ver[16] = "";
    if (!root_end || !host_attr(root, root_end, "fmiVersion", ver, sizeof ver)) {
        snprintf(err, len, "%s: no fmiModelDescription", path); free(xml); return 1;
    }
    m->version = ver[0] == '2' ? 2 : ver[0] == '3' ? 3 : 0;
    if (!m->version) { snprintf(err, len, "fmiVersion %s is not supported; allowed: 2.0, 3.0", ver); free(xml); return 1; }
    host_attr(root, root_end, m->version == 2 ? "guid" : "instantiationToken", m->guid, sizeof m->guid);
    const char *cs = strstr(xml, "<CoSimulation"), *cs_end = cs ? strchr(cs, '>') : NULL;
    if (!cs_end || !host_attr(cs, cs_end, "modelIdentifier", m->id, sizeof m->id)) {
        snprintf(err, len, "%s: not a co-simulation FMU", path); free(xml); return 1;
    }
    const char *mv = strstr(xml, "<ModelVariables"), *mv_end = mv ? strstr(mv, "</ModelVariables>") : NULL;
    for (const char *p = mv; p && mv_end && (p = strchr(p + 1, '<')) && p < mv_end;) {
        if (p[1] == '!' || p[1] == '/') continue;
        const char *end = strchr(p, '>');
        if (!end) break;
        if (m->version == 2) {
            if (strncmp(p, "<ScalarVariable", 15)) continue;
            const char *child = strchr(end, '<');  /* <Real .../> and friends */
            size_t n = child ? strcspn(child + 1, " />") : 0;
            if (host_add_var(m, p, end, child ? host_type_of(child + 1, n) : 0) < 0) break;
        } else {
            size_t n = strcspn(p + 1, " />\n\t");
            char t = host_type_of(p + 1, n);
            if (t && host_add_var(m, p, end, t) < 0) break;
        }
    }
    free(xml);
    if (!platform) platform = m->version == 2 ? HOST_PLATFORM_FMI2 : HOST_PLATFORM_FMI3;
    snprintf(path, sizeof path, "%s/binaries/%s/%s%s", m->dir, platform, m->id, HOST_EXT);
    m->lib = host_dlopen(path);
    if (!m->lib) { snprintf(err, len, "loading %s: %s", path, host_dlerror()); free(m->vars); m->vars = NULL; return 1; }
    return 0;
}

static inline int host_load(HostFMU *m, const char *dir, char *err, size_t len) {
    return host_load_from(m, dir, NULL, err, len);
}

static inline void host_unload(HostFMU *m) {
    if (m->lib) host_dlclose(m->lib);
    free(m->vars);
    memset(m, 0, sizeof *m);
}

static inline void * host_sym(HostFMU *m, const char *name) {
    void *f = host_dlsym(m->lib, name);
    if (!f) { fprintf(stderr, "%s: missing function %s\n", m->id, name); exit(2); }
    return f;
}

static inline const HostVar *host_find(const HostFMU *m, const char *name) {
    for (int i = 0; i < m->n; i++) if (!strcmp(m->vars[i].name, name)) return &m->vars[i];
    return NULL;
}

/* FMI 2: file URI of the resources directory; FMI 3: its path with a trailing slash */
static inline void host_resources(const HostFMU *m, char *out, size_t len) {
#if defined(_WIN32)
    snprintf(out, len, m->version == 2 ? "file:///%s/resources" : "%s\\resources\\", m->dir);
    if (m->version == 2) for (char *c = out; *c; c++) if (*c == '\\') *c = '/';
#else
    snprintf(out, len, m->version == 2 ? "file://%s/resources" : "%s/resources/", m->dir);
#endif
}

#endif
