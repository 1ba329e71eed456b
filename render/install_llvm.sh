#!/usr/bin/env bash
# Mitsuba's llvm_ad_rgb variant needs LLVM >= 15 and crashes on 15/16 on some CPUs: install Debian's
# libllvm19. Where apt is unavailable (or we are not root) the renderer falls back to scalar_rgb.
set -u
lib=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1
if [ -e "$lib" ]; then exit 0; fi
if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19) >/dev/null 2>&1 \
    && echo "installed libllvm19" && exit 0
fi
echo "warning: libllvm19 not installed; Mitsuba renders with the slower scalar_rgb variant" >&2
exit 0
