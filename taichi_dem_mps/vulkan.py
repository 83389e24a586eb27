"""Is there a Vulkan device? GGUI (the sandbox's window, the offscreen renderer) draws through
Vulkan, and the ways it fails without one are bad for a user: an onscreen window can kill the
process, an offscreen one raises a bare RuntimeError from deep inside Taichi. Asking the system's
Vulkan loader first lets both say what to install instead.
"""

import ctypes
import ctypes.util

INSTALL_HINT = "apt-get install mesa-vulkan-drivers"  # Debian's CPU Vulkan (lavapipe)


class VulkanMissing(RuntimeError):
    """No Vulkan device, so GGUI cannot draw here; the message says what to install. Defined
    here, not beside GGUI, so that a command line can catch it without importing Taichi."""


class _VkInstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p), ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.c_void_p), ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.c_void_p), ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.c_void_p)]


VK_PHYSICAL_DEVICE_TYPE_CPU = 4  # the Vulkan spec's VkPhysicalDeviceType: lavapipe, SwiftShader
# VkPhysicalDeviceProperties is some 820 bytes (its limits vary by header version); room to spare.
PROPERTIES_BYTES = 4096
DEVICE_TYPE_OFFSET = 16  # after apiVersion, driverVersion, vendorID, deviceID (uint32 each)


def vulkan_device_types():
    """The VkPhysicalDeviceType of each Vulkan device the system's loader finds (none without
    a loader or a driver): the same loader GGUI uses, asked directly so that a missing driver
    is a message, not a crash."""
    try:
        vk = ctypes.CDLL(ctypes.util.find_library("vulkan") or "libvulkan.so.1")
    except OSError:
        return []
    info = _VkInstanceCreateInfo(sType=1)  # VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO
    instance = ctypes.c_void_p()
    if vk.vkCreateInstance(ctypes.byref(info), None, ctypes.byref(instance)) != 0:
        return []
    count = ctypes.c_uint32(0)
    vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None)
    devices = (ctypes.c_void_p * count.value)()
    vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), devices)
    types = []
    for device in devices[:count.value]:
        props = ctypes.create_string_buffer(PROPERTIES_BYTES)
        vk.vkGetPhysicalDeviceProperties(ctypes.c_void_p(device), props)
        types.append(int.from_bytes(props.raw[DEVICE_TYPE_OFFSET:DEVICE_TYPE_OFFSET + 4], "little"))
    vk.vkDestroyInstance(instance, None)
    return types


def vulkan_device_count():
    return len(vulkan_device_types())


def vulkan_gpu_count():
    """Vulkan devices that are not the CPU emulating one: a software Vulkan runs the simulation
    slower than Taichi's own CPU backend."""
    return sum(t != VK_PHYSICAL_DEVICE_TYPE_CPU for t in vulkan_device_types())
