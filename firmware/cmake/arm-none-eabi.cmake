# Toolchain file for the STM32F407 boards (Cortex-M4F, hard-float single precision).
# Used by the hardware_stack, core15 and qemu presets (firmware/CMakePresets.json).
# Debian packages: gcc-arm-none-eabi, libnewlib-arm-none-eabi (binutils come with them).
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR cortex-m4)

set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_ASM_COMPILER arm-none-eabi-gcc)
set(CMAKE_OBJCOPY arm-none-eabi-objcopy CACHE FILEPATH "objcopy")
set(CMAKE_SIZE arm-none-eabi-size CACHE FILEPATH "size")

# try_compile cannot link a bare-metal executable without a linker script.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)

set(LH_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16")
set(CMAKE_C_FLAGS_INIT "${LH_CPU_FLAGS} -ffunction-sections -fdata-sections")
set(CMAKE_ASM_FLAGS_INIT "${LH_CPU_FLAGS}")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${LH_CPU_FLAGS} -Wl,--gc-sections")

set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)

# Marks the cross build for firmware/CMakeLists.txt (adds target/, skips host-only tests).
set(LH_TARGET ON CACHE BOOL "cross build for the STM32F407 boards")
