//! Simulated wall-clock time of a run (minutes since midnight), shown as the paper does, `09:00 AM`.

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// A time of day in minutes since midnight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ClockTime(pub u32);

impl ClockTime {
    /// Parses `HH:MM` (24-hour).
    pub fn parse(text: &str) -> Option<Self> {
        let (h, m) = text.split_once(':')?;
        let (h, m): (u32, u32) = (h.trim().parse().ok()?, m.trim().parse().ok()?);
        (h < 24 && m < 60).then_some(Self(h * 60 + m))
    }

    /// The time `minutes` later, wrapping at midnight.
    pub fn plus(self, minutes: u32) -> Self {
        const DAY: u32 = 24 * 60;
        // Reduced first: any number of minutes, even one read off a malformed message, is a time of day.
        Self((self.0 % DAY + minutes % DAY) % DAY)
    }

    /// The 12-hour form used in traces and prompts, e.g. `09:00 AM`, `12:20 PM`.
    pub fn label(self) -> String {
        let (h, m) = (self.0 / 60, self.0 % 60);
        let suffix = if h < 12 { "AM" } else { "PM" };
        let h12 = match h % 12 {
            0 => 12,
            x => x,
        };
        format!("{h12:02}:{m:02} {suffix}")
    }
}

impl fmt::Display for ClockTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:02}:{:02}", self.0 / 60, self.0 % 60)
    }
}

impl Serialize for ClockTime {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for ClockTime {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::parse(&s).ok_or_else(|| serde::de::Error::custom(format!("{s:?} is not a time of day as HH:MM")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_like_the_paper() {
        let nine = ClockTime::parse("09:00").unwrap();
        assert_eq!(nine.label(), "09:00 AM");
        assert_eq!(nine.plus(200).label(), "12:20 PM");
        assert_eq!(ClockTime::parse("00:10").unwrap().label(), "12:10 AM");
        assert!(ClockTime::parse("24:00").is_none());
        assert!(ClockTime::parse("nine").is_none());
    }

    #[test]
    fn any_number_of_minutes_is_a_time_of_day() {
        let nine = ClockTime::parse("09:00").unwrap();
        assert_eq!(nine.plus(24 * 60).label(), "09:00 AM");
        // u32::MAX minutes is 255 minutes past a whole number of days.
        assert_eq!(nine.plus(u32::MAX).label(), "01:15 PM");
    }
}
